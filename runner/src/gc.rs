//! `urbangs gc`: removes published artifacts and work directories that
//! the latest run did not use (run records and logs are kept); for a
//! batch, the latest run is every entry of the latest batch invocation.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};

use crate::record::RunRecord;
use crate::workspace::Workspace;

pub struct GcReport {
    pub removed: Vec<PathBuf>,
    pub bytes: u64,
}

fn dir_size(p: &Path) -> u64 {
    let Ok(meta) = std::fs::symlink_metadata(p) else {
        return 0;
    };
    if !meta.is_dir() {
        return meta.len();
    }
    std::fs::read_dir(p)
        .map(|rd| rd.flatten().map(|e| dir_size(&e.path())).sum())
        .unwrap_or(0)
}

pub fn gc(ws: &Workspace, dry_run: bool) -> anyhow::Result<GcReport> {
    let Some(latest) = RunRecord::latest(&ws.runs()) else {
        bail!(
            "{}: no run recorded yet, so nothing is known to be in use; run `urbangs run` first",
            ws.root.display()
        );
    };
    // A batch leaves one record per entry: the latest batch invocation as a
    // whole is "the latest run", or gc would delete every other entry.
    let records = match &latest.batch {
        Some(tag) => RunRecord::load_all(&ws.runs())
            .into_iter()
            .filter(|r| r.batch.as_ref().is_some_and(|t| t.batch_id == tag.batch_id))
            .collect(),
        None => vec![latest],
    };
    let keep: HashSet<(String, String)> = records
        .iter()
        .flat_map(|r| r.jobs.iter())
        .filter_map(|j| Some((j.stage.clone(), j.key.clone()?)))
        .collect();
    let mut report = GcReport {
        removed: vec![],
        bytes: 0,
    };
    for base in [ws.artifacts(), ws.root.join("work")] {
        let Ok(stages) = std::fs::read_dir(&base) else {
            continue;
        };
        for stage in stages.flatten() {
            let stage_name = stage.file_name().to_string_lossy().into_owned();
            let Ok(entries) = std::fs::read_dir(stage.path()) else {
                continue;
            };
            for e in entries.flatten() {
                let key = e.file_name().to_string_lossy().into_owned();
                if keep.contains(&(stage_name.clone(), key)) {
                    continue;
                }
                let path = e.path();
                report.bytes += dir_size(&path);
                if !dry_run {
                    std::fs::remove_dir_all(&path)
                        .with_context(|| format!("removing {}", path.display()))?;
                }
                report.removed.push(path);
            }
        }
    }
    Ok(report)
}
