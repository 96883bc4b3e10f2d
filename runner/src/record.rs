//! Run records: `<ws>/runs/<run-id>.json`. The format lives in
//! `urbangs_artifacts::run_record` (the run report reads it too).

<<<<<<< HEAD
pub use urbangs_artifacts::run_record::*;
=======
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JobState {
    /// Ran and published its artifact.
    Executed,
    /// Its artifact already existed.
    Cached,
    /// Ran (or could not start) and published nothing.
    Failed,
    /// Not run because an upstream stage failed.
    Blocked,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct JobRecord {
    pub stage: String,
    /// Fan-out item index, for `foreach` stages.
    #[serde(default)]
    pub item: Option<usize>,
    pub state: JobState,
    #[serde(default)]
    pub key: Option<String>,
    #[serde(default)]
    pub artifact: Option<PathBuf>,
    /// Exit code of the stage process (None if it did not run or was killed).
    #[serde(default)]
    pub exit_code: Option<i32>,
    /// Signal that killed it, if any.
    #[serde(default)]
    pub signal: Option<i32>,
    #[serde(default)]
    pub wall_s: Option<f64>,
    /// Peak resident set size of the stage process (wait4 ru_maxrss), KiB.
    #[serde(default)]
    pub peak_rss_kib: Option<u64>,
    #[serde(default)]
    pub device: Option<usize>,
    #[serde(default)]
    pub log: Option<PathBuf>,
    #[serde(default)]
    pub error: Option<String>,
}

impl JobRecord {
    pub fn new(stage: &str, item: Option<usize>, state: JobState) -> JobRecord {
        JobRecord {
            stage: stage.to_owned(),
            item,
            state,
            key: None,
            artifact: None,
            exit_code: None,
            signal: None,
            wall_s: None,
            peak_rss_kib: None,
            device: None,
            log: None,
            error: None,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunStatus {
    Running,
    Ok,
    Failed,
    Interrupted,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunRecord {
    pub run_id: String,
    pub pipeline: PathBuf,
    pub workspace: PathBuf,
    pub args: Vec<String>,
    pub started_unix: f64,
    #[serde(default)]
    pub finished_unix: Option<f64>,
    pub status: RunStatus,
    pub executed: usize,
    pub cached: usize,
    pub failed: usize,
    pub jobs: Vec<JobRecord>,
    /// Set when the run is one entry of `urbangs batch`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub batch: Option<crate::batch::BatchTag>,
}

impl RunRecord {
    pub fn path(runs_dir: &Path, run_id: &str) -> PathBuf {
        runs_dir.join(format!("{run_id}.json"))
    }

    pub fn save(&mut self, runs_dir: &Path) -> anyhow::Result<PathBuf> {
        let count = |s| self.jobs.iter().filter(|j| j.state == s).count();
        self.executed = count(JobState::Executed);
        self.cached = count(JobState::Cached);
        self.failed = count(JobState::Failed);
        std::fs::create_dir_all(runs_dir)
            .with_context(|| format!("cannot create {}", runs_dir.display()))?;
        let path = RunRecord::path(runs_dir, &self.run_id);
        let tmp = path.with_extension("json.tmp");
        std::fs::write(&tmp, serde_json::to_string_pretty(self)?)
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        std::fs::rename(&tmp, &path).with_context(|| format!("cannot write {}", path.display()))?;
        Ok(path)
    }

    /// All readable run records, oldest first.
    pub fn load_all(runs_dir: &Path) -> Vec<RunRecord> {
        let mut paths: Vec<PathBuf> = std::fs::read_dir(runs_dir)
            .map(|rd| {
                rd.flatten()
                    .map(|e| e.path())
                    .filter(|p| p.extension().is_some_and(|x| x == "json"))
                    .collect()
            })
            .unwrap_or_default();
        paths.sort();
        let mut records: Vec<RunRecord> = paths
            .iter()
            .filter_map(|p| {
                let text = std::fs::read_to_string(p).ok()?;
                serde_json::from_str(&text).ok()
            })
            .collect();
        records.sort_by(|a, b| a.started_unix.total_cmp(&b.started_unix));
        records
    }

    pub fn latest(runs_dir: &Path) -> Option<RunRecord> {
        RunRecord::load_all(runs_dir).pop()
    }
}
>>>>>>> batch
