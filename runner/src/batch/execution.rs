//! Running a batch: every entry checked before any runs, then each run in
//! turn (a failed entry does not stop the others), its outcome read back
//! from its run record, and the report written at the end.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::anyhow;
use urbangs_artifacts::metrics::Metrics;

use super::costs::fill_costs;
use super::file::{Batch, Entry, select};
use super::tables::{REPORT_MD, write_report};
use super::{BatchReport, BatchTag, EntryResult, EntryStatus, label};
use crate::executor::Executor;
use crate::jobs::Model;
use crate::pipeline::{Override, Pipeline};
use crate::progress::Progress;
use crate::record::{JobState, RunRecord, RunStatus};
use crate::run::{self, RunOptions};
use crate::signals;
use crate::stageinfo::StageInfos;
use crate::status;
use crate::workspace::{self, Workspace};

pub struct BatchOptions {
    pub workspace: Workspace,
    /// Report directory (default `<workspace>/batches/<name>/`).
    pub out: Option<PathBuf>,
    /// `--set` from the command line, applied to every entry last.
    pub set: Vec<Override>,
    /// Run only these entries (all when empty).
    pub only: Vec<String>,
    pub args: Vec<String>,
}
pub struct BatchOutcome {
    pub report: BatchReport,
    pub out_dir: PathBuf,
    pub interrupted: bool,
}

impl BatchOutcome {
    pub fn any_failed(&self) -> bool {
        self.report
            .entries
            .iter()
            .any(|e| e.status != EntryStatus::Ok)
    }
}
fn last_log_line(path: &Path) -> Option<String> {
    let text = std::fs::read_to_string(path).ok()?;
    text.lines()
        .rev()
        .map(str::trim)
        .find(|l| !l.is_empty())
        .map(str::to_owned)
}
fn entry_pipeline(entry: &Entry, cli: &[Override]) -> anyhow::Result<Pipeline> {
    let mut o = entry.overrides.clone();
    o.extend(cli.iter().cloned());
    Pipeline::load(&entry.pipeline, &o)
}

/// `--dry-run`: per entry, what `urbangs run --dry-run` would print.
/// Returns the names of the entries that cannot run as configured.
pub fn dry_run(batch: &Batch, opts: &BatchOptions) -> anyhow::Result<Vec<String>> {
    let mut infos = StageInfos::default();
    let mut bad = Vec::new();
    for entry in select(batch, &opts.only)? {
        println!("== {} ({})", entry.name, entry.pipeline.display());
        let prepared = entry_pipeline(entry, &opts.set).and_then(|p| {
            let model = Model::prepare(&p, &opts.workspace, &mut infos)?;
            let n = p.stages.len();
            let needed = p.needed(None);
            let forced = vec![false; n];
            let d = status::print_dry_run(&model, &needed, &forced);
            println!("   {} job(s) or stage(s) would run", d.would_run);
            Ok(d.errors)
        });
        match prepared {
            Ok(0) => {}
            Ok(_) => bad.push(entry.name.clone()),
            Err(e) => {
                println!("   error: {e:#}");
                bad.push(entry.name.clone());
            }
        }
    }
    println!(
        "dry run: a stage two entries configure identically runs once; its key is known only once its inputs exist"
    );
    Ok(bad)
}
/// Runs every selected entry (a failed one does not stop the others), then
/// writes the report. The caller holds the workspace lock and has installed
/// the signal handlers. `make_exec` gives each entry a fresh executor.
pub fn run_batch(
    batch: &Batch,
    opts: &BatchOptions,
    make_exec: &mut dyn FnMut() -> anyhow::Result<Box<dyn Executor>>,
    progress: &mut Progress,
) -> anyhow::Result<BatchOutcome> {
    let selected = select(batch, &opts.only)?;
    let started_unix = workspace::unix_now();
    let mut b = BatchRun {
        batch,
        opts,
        batch_id: workspace::new_run_id(),
        infos: StageInfos::default(),
        make_exec,
    };
    let mut results: Vec<EntryResult> = selected.iter().map(|e| not_run(e, &opts.set)).collect();
    let pipelines = b.check_entries(&selected, &mut results, progress);

    let mut interrupted = false;
    let n = selected.len();
    for (i, (entry, p)) in selected.iter().zip(&pipelines).enumerate() {
        let Some(p) = p else { continue };
        if signals::received().is_some() {
            interrupted = true;
            break;
        }
        progress.line(&format!(
            "[batch {}] entry {}/{n} '{}': {}{}",
            batch.name,
            i + 1,
            entry.name,
            entry.pipeline.display(),
            if results[i].overrides.is_empty() {
                String::new()
            } else {
                format!(" with {}", results[i].overrides.join(" "))
            }
        ));
        if b.run_entry(entry, p, &mut results[i], progress)? {
            interrupted = true;
            break;
        }
    }

    fill_costs(&opts.workspace, &mut results);
    let report = BatchReport {
        batch: batch.name.clone(),
        batch_id: b.batch_id,
        file: batch.path.clone(),
        workspace: opts.workspace.root.clone(),
        started_unix,
        finished_unix: workspace::unix_now(),
        entries: results,
    };
    let out_dir = opts
        .out
        .clone()
        .unwrap_or_else(|| opts.workspace.root.join("batches").join(&batch.name));
    write_report(&report, &out_dir)?;
    let ok = report
        .entries
        .iter()
        .filter(|e| e.status == EntryStatus::Ok)
        .count();
    progress.line(&format!(
        "[batch {}] {ok} of {} entries ok; report {}",
        batch.name,
        report.entries.len(),
        out_dir.join(REPORT_MD).display()
    ));
    Ok(BatchOutcome {
        report,
        out_dir,
        interrupted,
    })
}

/// An entry's result before it runs: its configuration, nothing measured.
fn not_run(e: &Entry, cli: &[Override]) -> EntryResult {
    EntryResult {
        name: e.name.clone(),
        status: EntryStatus::NotRun,
        error: None,
        note: e.note.clone(),
        pipeline: e.pipeline.clone(),
        overrides: e
            .overrides
            .iter()
            .chain(cli)
            .map(Override::display)
            .collect(),
        run_id: None,
        run_record: None,
        metrics_dir: None,
        metrics: None,
        jobs: vec![],
        this_run_wall_s: None,
    }
}

/// What every entry of one invocation shares.
struct BatchRun<'a> {
    batch: &'a Batch,
    opts: &'a BatchOptions,
    batch_id: String,
    infos: StageInfos,
    make_exec: &'a mut dyn FnMut() -> anyhow::Result<Box<dyn Executor>>,
}

impl BatchRun<'_> {
    /// Every entry's pipeline, loaded and prepared before any runs, so a
    /// typo in the last entry's overrides shows at once instead of after
    /// hours of the first ones. An entry that cannot run is marked failed
    /// and gets `None`.
    fn check_entries(
        &mut self,
        selected: &[&Entry],
        results: &mut [EntryResult],
        progress: &mut Progress,
    ) -> Vec<Option<Pipeline>> {
        let (batch, ws) = (self.batch, &self.opts.workspace);
        let mut pipelines = Vec::with_capacity(selected.len());
        for (entry, r) in selected.iter().zip(results.iter_mut()) {
            let checked = entry_pipeline(entry, &self.opts.set).and_then(|p| {
                Model::prepare(&p, ws, &mut self.infos)?;
                p.stage_index(&batch.metrics_stage).map_err(|_| {
                    anyhow!(
                        "{}: no stage '{}' produces the metrics the batch tables need (set `metrics_stage:` in {})",
                        p.path.display(),
                        batch.metrics_stage,
                        batch.path.display()
                    )
                })?;
                Ok(p)
            });
            match checked {
                Ok(p) => pipelines.push(Some(p)),
                Err(e) => {
                    let msg = format!("{e:#}");
                    progress.line(&format!(
                        "[batch {}] entry '{}' cannot run: {msg}",
                        batch.name, entry.name
                    ));
                    r.status = EntryStatus::Failed;
                    r.error = Some(msg);
                    pipelines.push(None);
                }
            }
        }
        pipelines
    }

    /// Runs one entry and fills in `r` from its run record; true when the
    /// run was interrupted (the batch stops there).
    fn run_entry(
        &mut self,
        entry: &Entry,
        p: &Pipeline,
        r: &mut EntryResult,
        progress: &mut Progress,
    ) -> anyhow::Result<bool> {
        let t0 = Instant::now();
        let outcome = (|| -> anyhow::Result<_> {
            let model = Model::prepare(p, &self.opts.workspace, &mut self.infos)?;
            let run_opts = RunOptions {
                needed: p.needed(None),
                forced: vec![false; p.stages.len()],
                args: self.opts.args.clone(),
                batch: Some(BatchTag {
                    batch: self.batch.name.clone(),
                    entry: entry.name.clone(),
                    batch_id: self.batch_id.clone(),
                }),
            };
            let mut exec = (self.make_exec)()?;
            run::run(&model, &run_opts, exec.as_mut(), progress)
        })();
        r.this_run_wall_s = Some(t0.elapsed().as_secs_f64());
        let outcome = match outcome {
            Ok(o) => o,
            Err(e) => {
                r.status = EntryStatus::Failed;
                r.error = Some(format!("{e:#}"));
                return Ok(false);
            }
        };
        r.run_record = Some(outcome.record_path.clone());
        let record: RunRecord = std::fs::read_to_string(&outcome.record_path)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .ok_or_else(|| anyhow!("cannot read back {}", outcome.record_path.display()))?;
        r.run_id = Some(record.run_id.clone());
        match outcome.status {
            RunStatus::Ok => read_metrics(r, &record, &self.batch.metrics_stage),
            RunStatus::Interrupted => {
                r.status = EntryStatus::Failed;
                r.error = Some("interrupted".into());
                return Ok(true);
            }
            RunStatus::Failed | RunStatus::Running => {
                r.status = EntryStatus::Failed;
                r.error = Some(failure_summary(&record, &outcome.record_path));
            }
        }
        Ok(false)
    }
}

/// A successful run's metrics, from the artifact of `metrics_stage`; the
/// entry fails when there is none or it does not read.
fn read_metrics(r: &mut EntryResult, record: &RunRecord, metrics_stage: &str) {
    let dir = record
        .jobs
        .iter()
        .find(|j| j.stage == metrics_stage && j.item.is_none())
        .and_then(|j| j.artifact.clone());
    match dir {
        None => {
            r.status = EntryStatus::Failed;
            r.error = Some(format!(
                "the run has no artifact of stage '{metrics_stage}'"
            ));
        }
        Some(d) => match Metrics::read(&d) {
            Ok(m) => {
                r.status = EntryStatus::Ok;
                r.metrics = Some(m);
                r.metrics_dir = Some(d);
            }
            Err(e) => {
                r.status = EntryStatus::Failed;
                r.error = Some(format!(
                    "stage '{metrics_stage}' did not leave readable metrics: {e}"
                ));
            }
        },
    }
}

/// Why a run failed: each failed job with its error and the last line of
/// its log (the stage's own message), or the record to look at.
fn failure_summary(record: &RunRecord, record_path: &Path) -> String {
    let firsts: Vec<String> = record
        .jobs
        .iter()
        .filter(|j| j.state == JobState::Failed)
        .map(|j| {
            let mut msg = format!(
                "{}: {}",
                label(&j.stage, j.item),
                j.error.as_deref().unwrap_or("failed")
            );
            if let Some(last) = j.log.as_deref().and_then(last_log_line) {
                msg += &format!(" (last log line: {last})");
            }
            msg
        })
        .collect();
    if firsts.is_empty() {
        format!("the run failed; see {}", record_path.display())
    } else {
        firsts.join("; ")
    }
}
