//! `urbangs batch BATCH.yaml`: many runs of the pipeline (scenes, ablation
//! switches, pruning methods), one report.
//!
//! Each entry is an ordinary `urbangs run` of its pipeline file with its own
//! overrides, through [`crate::run::run`], in one workspace under one lock.
//! Artifacts are content-addressed (stage id, executable, params, input
//! hashes), so stages that two entries configure identically are computed
//! once and shared: an ablation that only changes a training weight reuses
//! the dataset, the import and the priors, and one that only changes the
//! pruning method also reuses the coarse model. Each entry leaves its own run
//! record, tagged with [`BatchTag`] (batch name, entry name, invocation id),
//! which is how records of different entries are told apart (and how `gc`
//! keeps the artifacts of every entry of the latest batch).
//!
//! The report (`<workspace>/batches/<name>/` unless `--out` says otherwise)
//! holds the paper-shaped tables — rendering (SSIM/PSNR/LPIPS), geometry
//! (P/R/F1), efficiency (#GS, model size, peak RSS, time) and per-stage costs
//! — as `report.md` and one CSV each, plus `batch.json` with everything. The
//! quality numbers are the entries' `metrics.json`; the costs come from the
//! run records: a stage an entry took from the cache is charged what it cost
//! when it was executed (found by its cache key in the workspace's records),
//! so an entry's time is what computing it from scratch took, not how long
//! this invocation waited.
//!
//! [`file`] reads the batch file, [`execution`] runs its entries, [`costs`]
//! charges each job from the run records, and [`tables`] writes the report.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use urbangs_artifacts::metrics::Metrics;

pub mod costs;
pub mod execution;
pub mod file;
pub mod tables;

pub use crate::record::BatchTag;
pub use costs::JobCost;
pub use execution::{BatchOptions, BatchOutcome, dry_run, run_batch};
pub use file::{Batch, DEFAULT_METRICS_STAGE, Entry, select};
pub use tables::{
    BATCH_JSON, EFFICIENCY_CSV, GEOMETRY_CSV, RENDERING_CSV, REPORT_MD, STAGES_CSV, csv_files,
    markdown, write_report,
};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EntryStatus {
    Ok,
    Failed,
    /// Not run: the batch was interrupted before it.
    NotRun,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EntryResult {
    pub name: String,
    pub status: EntryStatus,
    pub error: Option<String>,
    pub note: Option<String>,
    pub pipeline: PathBuf,
    /// The overrides in the order applied, `key=value`.
    pub overrides: Vec<String>,
    pub run_id: Option<String>,
    pub run_record: Option<PathBuf>,
    pub metrics_dir: Option<PathBuf>,
    pub metrics: Option<Metrics>,
    pub jobs: Vec<JobCost>,
    /// Wall time of this entry in this invocation (cached stages cost ~0).
    pub this_run_wall_s: Option<f64>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct BatchReport {
    pub batch: String,
    pub batch_id: String,
    pub file: PathBuf,
    pub workspace: PathBuf,
    pub started_unix: f64,
    pub finished_unix: f64,
    pub entries: Vec<EntryResult>,
}

/// A job's label: `stage`, or `stage[item]` for a fan-out item.
pub(crate) fn label(stage: &str, item: Option<usize>) -> String {
    match item {
        Some(i) => format!("{stage}[{i}]"),
        None => stage.to_owned(),
    }
}
