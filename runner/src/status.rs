//! `urbangs status` and `urbangs run --dry-run`: what a run would find,
//! without running anything. Keys are known as far as upstream artifacts
//! exist; below a stage that would rerun, keys are unknown until it has.

use serde::Serialize;

use crate::plan::{JobPlan, Model, Produced, StageOutput};
use crate::record::{JobState, RunRecord};

pub enum JobView {
    Cached(Produced),
    NotCached,
    Unusable(String),
}

/// Why a stage's jobs are not known yet.
pub enum Unknown {
    /// The dataset generator while `dataset.path` is set, or a converter
    /// of another dataset kind (the reason).
    Skipped(String),
    /// An upstream stage has no usable artifact yet.
    Waits(String),
    /// The stage cannot be planned (no executable, no fan-out list, ...).
    Error(String),
}

impl Unknown {
    fn note(&self) -> String {
        match self {
            Unknown::Skipped(why) => format!("skipped: {why}"),
            Unknown::Waits(d) => format!("after {d} runs"),
            Unknown::Error(e) => e.clone(),
        }
    }
}

pub struct StageView {
    pub stage: usize,
    pub jobs: Vec<(JobPlan, JobView)>,
    pub unknown: Option<Unknown>,
}

pub fn snapshot(model: &Model, needed: &[bool], forced: &[bool]) -> Vec<StageView> {
    let p = model.pipeline;
    let mut outputs: Vec<Option<StageOutput>> = vec![None; p.stages.len()];
    let mut views = Vec::new();
    for &s in &p.order {
        if let Some(why) = p.skip_reason(s) {
            views.push(StageView {
                stage: s,
                jobs: vec![],
                unknown: Some(Unknown::Skipped(why)),
            });
            continue;
        }
        if !needed[s] {
            continue;
        }
        // Name the nearest unfinished upstream stage (latest in DAG order).
        let waits = p
            .order
            .iter()
            .rev()
            .find(|&&d| p.stages[s].deps().contains(&d) && outputs[d].is_none());
        if let Some(&d) = waits {
            views.push(StageView {
                stage: s,
                jobs: vec![],
                unknown: Some(Unknown::Waits(p.stages[d].id.clone())),
            });
            continue;
        }
        let jobs = match model.expand(s, &outputs) {
            Ok(j) => j,
            Err(msg) => {
                views.push(StageView {
                    stage: s,
                    jobs: vec![],
                    unknown: Some(Unknown::Error(msg)),
                });
                continue;
            }
        };
        let mut all = !forced[s];
        let mut items = Vec::new();
        let mut out = Vec::new();
        for job in jobs {
            let v = match model.lookup(&job) {
                Ok(Some(prod)) => {
                    out.push(prod.clone());
                    JobView::Cached(prod)
                }
                Ok(None) => JobView::NotCached,
                Err(why) => JobView::Unusable(why),
            };
            all &= matches!(v, JobView::Cached(_));
            items.push((job, v));
        }
        if all {
            outputs[s] = Some(StageOutput {
                fanned: p.stages[s].foreach.is_some(),
                items: out,
            });
        }
        views.push(StageView {
            stage: s,
            jobs: items,
            unknown: None,
        });
    }
    views
}

/// One row of `urbangs status`.
#[derive(Debug, Serialize)]
pub struct StatusRow {
    pub stage: String,
    pub item: Option<usize>,
    /// cached | stale | failed | missing | skipped
    pub state: &'static str,
    pub key: Option<String>,
    pub artifact: Option<String>,
    pub last_wall_s: Option<f64>,
    pub note: Option<String>,
}

pub fn status_rows(model: &Model, needed: &[bool]) -> Vec<StatusRow> {
    let p = model.pipeline;
    let records = RunRecord::load_all(&model.ws.runs());
    let forced = vec![false; p.stages.len()];
    let mut rows = Vec::new();
    // Newest first: the latest record that mentions a key or stage wins.
    let last = |stage: &str, key: Option<&str>| {
        records.iter().rev().flat_map(|r| r.jobs.iter()).find(|j| {
            j.stage == stage
                && key.is_none_or(|k| j.key.as_deref() == Some(k))
                && matches!(
                    j.state,
                    JobState::Executed | JobState::Failed | JobState::Cached
                )
        })
    };
    let last_wall = |stage: &str, key: Option<&str>| {
        records
            .iter()
            .rev()
            .flat_map(|r| r.jobs.iter())
            .find(|j| {
                j.stage == stage
                    && j.state == JobState::Executed
                    && key.is_none_or(|k| j.key.as_deref() == Some(k))
            })
            .and_then(|j| j.wall_s)
    };
    for v in snapshot(model, needed, &forced) {
        let id = &p.stages[v.stage].id;
        let older = model.ws.has_any_artifact(id);
        let fallback = |failed: bool| {
            if failed {
                "failed"
            } else if older {
                "stale"
            } else {
                "missing"
            }
        };
        if let Some(u) = v.unknown {
            let failed = last(id, None).is_some_and(|j| j.state == JobState::Failed);
            rows.push(StatusRow {
                stage: id.clone(),
                item: None,
                state: match u {
                    Unknown::Skipped(_) => "skipped",
                    _ => fallback(failed),
                },
                key: None,
                artifact: None,
                last_wall_s: last_wall(id, None),
                note: Some(u.note()),
            });
            continue;
        }
        if v.jobs.is_empty() {
            rows.push(StatusRow {
                stage: id.clone(),
                item: None,
                state: "cached",
                key: None,
                artifact: None,
                last_wall_s: None,
                note: Some("fan-out over 0 items".into()),
            });
        }
        for (job, jv) in v.jobs {
            let key = job.key.clone();
            let failed = last(id, Some(&key)).is_some_and(|j| j.state == JobState::Failed);
            let (state, artifact, note) = match jv {
                JobView::Cached(prod) => ("cached", Some(prod.dir.display().to_string()), None),
                JobView::NotCached => (fallback(failed), None, None),
                JobView::Unusable(why) => (fallback(failed), None, Some(why)),
            };
            rows.push(StatusRow {
                stage: id.clone(),
                item: job.item.as_ref().map(|i| i.index),
                state,
                last_wall_s: last_wall(id, Some(&key)),
                key: Some(key),
                artifact,
                note,
            });
        }
    }
    rows
}

pub fn print_status(rows: &[StatusRow]) {
    println!(
        "{:<16} {:<8} {:<32} {:>9}  ARTIFACT / NOTE",
        "STAGE", "STATE", "KEY", "LAST"
    );
    for r in rows {
        let name = match r.item {
            Some(i) => format!("{}[{i}]", r.stage),
            None => r.stage.clone(),
        };
        let last = r
            .last_wall_s
            .map(|s| format!("{s:.1}s"))
            .unwrap_or_else(|| "-".into());
        let what = r
            .artifact
            .clone()
            .or_else(|| r.note.clone())
            .unwrap_or_default();
        println!(
            "{name:<16} {:<8} {:<32} {last:>9}  {what}",
            r.state,
            r.key.as_deref().unwrap_or("-")
        );
    }
}

/// `run --dry-run`: what would happen, stage by stage.
pub fn print_dry_run(model: &Model, needed: &[bool], forced: &[bool]) -> usize {
    let p = model.pipeline;
    let mut would_run = 0;
    for v in snapshot(model, needed, forced) {
        let id = &p.stages[v.stage].id;
        if let Some(u) = v.unknown {
            let what = match u {
                Unknown::Skipped(_) => "skip",
                Unknown::Waits(_) => "run",
                Unknown::Error(_) => "error",
            };
            if what == "run" {
                would_run += 1;
            }
            println!("{id:<16} {what:<10} {}", u.note());
            continue;
        }
        if v.jobs.is_empty() {
            println!("{id:<16} {:<10} fan-out over 0 items", "nothing");
        }
        for (job, jv) in v.jobs {
            let label = job.label(p);
            match jv {
                JobView::Cached(prod) if !forced[v.stage] => {
                    println!("{label:<16} {:<10} {}", "cached", prod.dir.display())
                }
                JobView::Cached(_) => {
                    would_run += 1;
                    println!("{label:<16} {:<10} key {} (forced)", "run", job.key)
                }
                JobView::NotCached => {
                    would_run += 1;
                    println!("{label:<16} {:<10} key {}", "run", job.key)
                }
                JobView::Unusable(why) => {
                    would_run += 1;
                    println!("{label:<16} {:<10} key {} ({why})", "run", job.key)
                }
            }
        }
    }
    would_run
}
