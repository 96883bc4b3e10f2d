//! What each job of an entry cost: wall time and peak RSS from the run
//! record that executed its cache key, so a stage an entry took from the
//! cache (or shared with another entry) is charged its original cost.

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

use super::{EntryResult, label};
use crate::record::{JobState, RunRecord};
use crate::workspace::Workspace;

/// What one stage (or fan-out item) of an entry cost when it was executed.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct JobCost {
    pub stage: String,
    pub item: Option<usize>,
    /// State in this entry's run: executed, cached, failed, blocked.
    pub state: JobState,
    pub key: Option<String>,
    /// From the record that executed this key (None: no record has it).
    pub wall_s: Option<f64>,
    pub peak_rss_kib: Option<u64>,
    /// The run that executed it.
    pub executed_in: Option<String>,
}

impl EntryResult {
    /// Sum of the stage wall times: the entry's cost from scratch. None if
    /// some stage's cost is unknown.
    pub fn total_wall_s(&self) -> Option<f64> {
        let ran: Vec<&JobCost> = self
            .jobs
            .iter()
            .filter(|j| matches!(j.state, JobState::Executed | JobState::Cached))
            .collect();
        if ran.is_empty() {
            return None;
        }
        ran.iter().map(|j| j.wall_s).sum()
    }

    /// The largest peak RSS of any stage, and that stage's label.
    pub fn peak_rss(&self) -> Option<(u64, String)> {
        self.jobs
            .iter()
            .filter_map(|j| j.peak_rss_kib.map(|k| (k, label(&j.stage, j.item))))
            .max_by_key(|(k, _)| *k)
    }
}
/// What a job cost where it executed: wall seconds, peak RSS (KiB), run id.
type ExecutedCost = (Option<f64>, Option<u64>, String);

/// Charges every job of every entry what it cost in the run that executed
/// its key (the latest such run).
pub(super) fn fill_costs(ws: &Workspace, results: &mut [EntryResult]) {
    let records = RunRecord::load_all(&ws.runs());
    // Keyed by (stage, cache key).
    let mut executed: HashMap<(String, String), ExecutedCost> = HashMap::new();
    for rec in &records {
        for j in &rec.jobs {
            if let (JobState::Executed, Some(k)) = (j.state, &j.key) {
                executed.insert(
                    (j.stage.clone(), k.clone()),
                    (j.wall_s, j.peak_rss_kib, rec.run_id.clone()),
                );
            }
        }
    }
    for r in results.iter_mut() {
        let Some(run_id) = &r.run_id else { continue };
        let Some(rec) = records.iter().find(|x| &x.run_id == run_id) else {
            continue;
        };
        r.jobs = rec
            .jobs
            .iter()
            .map(|j| {
                let mut c = JobCost {
                    stage: j.stage.clone(),
                    item: j.item,
                    state: j.state,
                    key: j.key.clone(),
                    wall_s: None,
                    peak_rss_kib: None,
                    executed_in: None,
                };
                match j.state {
                    JobState::Executed
                    | JobState::Failed
                    | JobState::Running
                    | JobState::Interrupted => {
                        c.wall_s = j.wall_s;
                        c.peak_rss_kib = j.peak_rss_kib;
                        c.executed_in = Some(run_id.clone());
                    }
                    JobState::Cached => {
                        if let Some((w, p, id)) = j
                            .key
                            .as_ref()
                            .and_then(|k| executed.get(&(j.stage.clone(), k.clone())))
                        {
                            c.wall_s = *w;
                            c.peak_rss_kib = *p;
                            c.executed_in = Some(id.clone());
                        }
                    }
                    JobState::Blocked => {}
                }
                c
            })
            .collect();
    }
}
/// A stage's wall time (summed over fan-out items) and peak RSS (max) in an
/// entry; None where unknown.
pub(super) fn stage_cost(e: &EntryResult, stage: &str) -> (Option<f64>, Option<u64>) {
    let jobs: Vec<&JobCost> = e
        .jobs
        .iter()
        .filter(|j| j.stage == stage && matches!(j.state, JobState::Executed | JobState::Cached))
        .collect();
    if jobs.is_empty() {
        return (None, None);
    }
    let wall = jobs.iter().map(|j| j.wall_s).sum::<Option<f64>>();
    let peak = jobs.iter().filter_map(|j| j.peak_rss_kib).max();
    (wall, peak)
}
