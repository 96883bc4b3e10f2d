//! Run records: `<ws>/runs/<run-id>.json`, rewritten after every job so a
//! killed runner still leaves an honest account of what it did. The runner
//! writes them; the run report reads them, hence they live here with the
//! other on-disk formats (`urbangs_runner::record` re-exports them).

use std::path::{Path, PathBuf};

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
    /// Started and not finished when the record was last written: still
    /// running if the run's runner is alive, else the runner was killed.
    Running,
    /// Stopped by Ctrl-C / SIGTERM; published nothing.
    Interrupted,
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
    pub batch: Option<BatchTag>,
}

/// Marks a run record as one entry of a batch invocation.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct BatchTag {
    /// The batch's name.
    pub batch: String,
    pub entry: String,
    /// One id per `urbangs batch` invocation (shared by its entries' records).
    pub batch_id: String,
}

impl RunRecord {
    pub fn path(runs_dir: &Path, run_id: &str) -> PathBuf {
        runs_dir.join(format!("{run_id}.json"))
    }

    pub fn save(&mut self, runs_dir: &Path) -> std::io::Result<PathBuf> {
        let count = |s| self.jobs.iter().filter(|j| j.state == s).count();
        self.executed = count(JobState::Executed);
        self.cached = count(JobState::Cached);
        self.failed = count(JobState::Failed);
        let named = |what: &Path, e: std::io::Error| {
            std::io::Error::new(e.kind(), format!("cannot write {}: {e}", what.display()))
        };
        std::fs::create_dir_all(runs_dir).map_err(|e| named(runs_dir, e))?;
        let path = RunRecord::path(runs_dir, &self.run_id);
        let text = serde_json::to_string_pretty(self).expect("a run record serialises");
        crate::atomic_file::write_atomic(&path, text.as_bytes()).map_err(|e| named(&path, e))?;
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

    /// The record of the run that executed the job with this stage id,
    /// fan-out item and cache key: where a cached job's wall time and peak
    /// memory were measured. `records` as from [`RunRecord::load_all`].
    pub fn executed_in<'a>(
        records: &'a [RunRecord],
        stage: &str,
        item: Option<usize>,
        key: &str,
    ) -> Option<(&'a RunRecord, &'a JobRecord)> {
        records.iter().rev().find_map(|r| {
            r.jobs
                .iter()
                .find(|j| {
                    j.state == JobState::Executed
                        && j.stage == stage
                        && j.item == item
                        && j.key.as_deref() == Some(key)
                })
                .map(|j| (r, j))
        })
    }
}
