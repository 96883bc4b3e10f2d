//! `urbangs status` and `urbangs run --dry-run`: what a run would find,
//! without running anything. Keys are known as far as upstream artifacts
//! exist; below a stage that would rerun, keys are unknown until it has.

use serde::Serialize;

use crate::jobs::{JobPlan, Model, Produced, StageOutput};
use crate::record::{JobRecord, JobState, RunRecord};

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
                Err(why) => JobView::Unusable(why.to_string()),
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

/// What a job's latest record says it is. A job recorded as running is
/// running only while its run's runner (the pid at the end of the run id)
/// holds the workspace lock; otherwise the runner died under it.
fn last_state(record: &RunRecord, job: &JobRecord, live: Option<u32>) -> &'static str {
    match job.state {
        JobState::Executed => "executed",
        JobState::Cached => "cached",
        JobState::Failed => "failed",
        JobState::Blocked => "blocked",
        JobState::Interrupted => "interrupted",
        JobState::Running => {
            let runner = record
                .run_id
                .rsplit('-')
                .next()
                .and_then(|p| p.parse().ok());
            if live.is_some() && live == runner {
                "running"
            } else {
                "interrupted"
            }
        }
    }
}

/// One row of `urbangs status`.
#[derive(Debug, Serialize)]
pub struct StatusRow {
    pub stage: String,
    pub item: Option<usize>,
    /// cached | running | interrupted | failed | stale | missing | skipped
    pub state: &'static str,
    pub key: Option<String>,
    pub artifact: Option<String>,
    pub last_wall_s: Option<f64>,
    pub note: Option<String>,
}

pub fn status_rows(model: &Model, needed: &[bool]) -> Vec<StatusRow> {
    let p = model.pipeline;
    let records = RunRecord::load_all(&model.ws.runs());
    let live = model.ws.lock_holder();
    let forced = vec![false; p.stages.len()];
    let mut rows = Vec::new();
    // Newest first: the latest record that mentions a key or stage wins.
    let last = |stage: &str, key: Option<&str>| {
        records.iter().rev().find_map(|r| {
            let j = r.jobs.iter().find(|j| {
                j.stage == stage
                    && key.is_none_or(|k| j.key.as_deref() == Some(k))
                    && !matches!(j.state, JobState::Blocked)
            })?;
            Some(last_state(r, j, live))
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
        // A job without a usable artifact is what its last run left it as
        // (running, interrupted, failed), else stale or missing.
        let fallback = |last: Option<&'static str>| match last {
            Some(s @ ("running" | "interrupted" | "failed")) => s,
            _ if older => "stale",
            _ => "missing",
        };
        if let Some(u) = v.unknown {
            rows.push(StatusRow {
                stage: id.clone(),
                item: None,
                state: match u {
                    Unknown::Skipped(_) => "skipped",
                    _ => fallback(last(id, None)),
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
            let last = last(id, Some(&key));
            let (state, artifact, note) = match jv {
                JobView::Cached(prod) => ("cached", Some(prod.dir.display().to_string()), None),
                JobView::NotCached => (fallback(last), None, None),
                JobView::Unusable(why) => (fallback(last), None, Some(why)),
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

/// What `run --dry-run` found.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DryRun {
    /// Jobs (or stages whose jobs are not known yet) that would run.
    pub would_run: usize,
    /// Stages that cannot be planned (a bad dataset, a missing executable):
    /// the run would fail, so the dry run exits 2.
    pub errors: usize,
}

/// `run --dry-run`: what would happen, stage by stage.
pub fn print_dry_run(model: &Model, needed: &[bool], forced: &[bool]) -> DryRun {
    let p = model.pipeline;
    let mut would_run = 0;
    let mut errors = 0;
    for v in snapshot(model, needed, forced) {
        let id = &p.stages[v.stage].id;
        if let Some(u) = v.unknown {
            let what = match u {
                Unknown::Skipped(_) => "skip",
                Unknown::Waits(_) => "run",
                Unknown::Error(_) => "error",
            };
            match what {
                "run" => would_run += 1,
                "error" => errors += 1,
                _ => {}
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
    DryRun { would_run, errors }
}
