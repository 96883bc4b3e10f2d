//! The workspace directory and its layout:
//!
//! ```text
//! <ws>/.lock                              held by the running `urbangs run` (pid inside)
//! <ws>/artifacts/<stage>/<key>/           published artifacts (manifest.json + files)
//! <ws>/artifacts/<stage>/.partial-<key>-<run>/  a job's output while it runs
//! <ws>/work/<stage>/<key>/                resumable state; survives failures
//! <ws>/logs/<run>/<job>.{log,events.jsonl,spec.json}
//! <ws>/runs/<run>.json                    run records
//! ```

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::{Context, anyhow};
use fs4::FileExt;

pub const PARTIAL_PREFIX: &str = ".partial-";

#[derive(Clone, Debug)]
pub struct Workspace {
    pub root: PathBuf,
}

impl Workspace {
    pub fn new(root: &Path) -> Workspace {
        let root = if root.is_absolute() {
            root.to_owned()
        } else {
            std::env::current_dir()
                .map(|d| d.join(root))
                .unwrap_or_else(|_| root.to_owned())
        };
        Workspace { root }
    }

    pub fn artifacts(&self) -> PathBuf {
        self.root.join("artifacts")
    }

    pub fn artifact_dir(&self, stage: &str, key: &str) -> PathBuf {
        self.artifacts().join(stage).join(key)
    }

    pub fn partial_dir(&self, stage: &str, key: &str, run_id: &str) -> PathBuf {
        self.artifacts()
            .join(stage)
            .join(format!("{PARTIAL_PREFIX}{key}-{run_id}"))
    }

    pub fn work_dir(&self, stage: &str, key: &str) -> PathBuf {
        self.root.join("work").join(stage).join(key)
    }

    pub fn log_dir(&self, run_id: &str) -> PathBuf {
        self.root.join("logs").join(run_id)
    }

    pub fn runs(&self) -> PathBuf {
        self.root.join("runs")
    }

    /// Takes the workspace lock or says who holds it ([`Locked`], which the
    /// command line reports with its own exit code).
    pub fn lock(&self) -> anyhow::Result<WorkspaceLock> {
        if self.root.exists() && !self.root.is_dir() {
            return Err(anyhow!(
                "workspace {} is a file, not a directory; pass --workspace DIR (a new or existing folder)",
                self.root.display()
            ));
        }
        std::fs::create_dir_all(&self.root)
            .with_context(|| format!("cannot create workspace {}", self.root.display()))?;
        let path = self.root.join(".lock");
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .with_context(|| format!("cannot open {}", path.display()))?;
        match FileExt::try_lock(&file) {
            Ok(()) => {}
            Err(fs4::TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                let holder = holder.trim();
                return Err(Locked {
                    workspace: self.root.clone(),
                    holder: if holder.is_empty() {
                        "unknown".into()
                    } else {
                        holder.to_owned()
                    },
                }
                .into());
            }
            Err(fs4::TryLockError::Error(e)) => {
                return Err(anyhow!("cannot lock {}: {e}", path.display()));
            }
        }
        file.set_len(0)?;
        file.rewind()?;
        write!(file, "{}", std::process::id())?;
        file.flush()?;
        Ok(WorkspaceLock { _file: file })
    }

    /// The pid of the `urbangs run` holding the workspace lock right now, if
    /// any (`status` tells a live run from one that was killed by it).
    pub fn lock_holder(&self) -> Option<u32> {
        let mut file = OpenOptions::new()
            .read(true)
            .open(self.root.join(".lock"))
            .ok()?;
        match FileExt::try_lock_shared(&file) {
            Ok(()) => None,
            Err(_) => {
                let mut holder = String::new();
                file.read_to_string(&mut holder).ok()?;
                holder.trim().parse().ok()
            }
        }
    }

    /// Removes the temporaries of run records a killed runner was writing
    /// (`runs/*.json.tmp`; the record itself is renamed into place whole).
    /// Returns how many were removed.
    pub fn sweep_record_temporaries(&self) -> anyhow::Result<usize> {
        let mut n = 0;
        let Ok(entries) = std::fs::read_dir(self.runs()) else {
            return Ok(0);
        };
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().ends_with(".json.tmp") {
                std::fs::remove_file(e.path())
                    .with_context(|| format!("removing stale {}", e.path().display()))?;
                n += 1;
            }
        }
        Ok(n)
    }

    /// Removes output directories of runs that died (the lock guarantees
    /// nobody is writing them). Returns how many were removed.
    pub fn sweep_partials(&self) -> anyhow::Result<usize> {
        let mut n = 0;
        let Ok(stages) = std::fs::read_dir(self.artifacts()) else {
            return Ok(0);
        };
        for stage in stages.flatten() {
            let Ok(entries) = std::fs::read_dir(stage.path()) else {
                continue;
            };
            for e in entries.flatten() {
                if e.file_name().to_string_lossy().starts_with(PARTIAL_PREFIX) {
                    std::fs::remove_dir_all(e.path())
                        .with_context(|| format!("removing stale {}", e.path().display()))?;
                    n += 1;
                }
            }
        }
        Ok(n)
    }

    /// Does any published artifact of `stage` exist (for "stale")?
    pub fn has_any_artifact(&self, stage: &str) -> bool {
        std::fs::read_dir(self.artifacts().join(stage))
            .map(|rd| {
                rd.flatten()
                    .any(|e| !e.file_name().to_string_lossy().starts_with('.'))
            })
            .unwrap_or(false)
    }
}

/// Another run holds the workspace lock.
#[derive(Debug)]
pub struct Locked {
    pub workspace: PathBuf,
    /// Its pid, as the lock file says.
    pub holder: String,
}

impl std::fmt::Display for Locked {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "workspace {} is locked by another urbangs run (pid {}); wait for it to finish or stop it",
            self.workspace.display(),
            self.holder
        )
    }
}

impl std::error::Error for Locked {}

/// Released when dropped (or when the process dies).
pub struct WorkspaceLock {
    _file: File,
}

/// `20261213T011500Z042-4242` (time, milliseconds, pid): sortable and unique.
pub fn new_run_id() -> String {
    // Two runs of one process (batch entries that are all cached) can start
    // within a millisecond; each takes a later millisecond than the last, so
    // no record overwrites another.
    static LAST_MS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let now = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap_or_default()
        .as_millis() as u64;
    let prev = LAST_MS
        .fetch_update(
            std::sync::atomic::Ordering::SeqCst,
            std::sync::atomic::Ordering::SeqCst,
            |last| Some(now.max(last + 1)),
        )
        .expect("the update always succeeds");
    let ms = now.max(prev + 1);
    format!(
        "{}{:03}-{}",
        utc_stamp(ms / 1000),
        ms % 1000,
        std::process::id()
    )
}

pub fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// `YYYYMMDDTHHMMSSZ` from Unix seconds (days-to-civil, proleptic Gregorian).
fn utc_stamp(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_ids_of_one_process_are_unique_and_sorted() {
        let ids: Vec<String> = (0..200).map(|_| new_run_id()).collect();
        let mut sorted = ids.clone();
        sorted.sort();
        sorted.dedup();
        assert_eq!(sorted, ids);
    }

    #[test]
    fn stamps() {
        assert_eq!(utc_stamp(0), "19700101T000000Z");
        assert_eq!(utc_stamp(951_782_400 + 3661), "20000229T010101Z");
        assert_eq!(utc_stamp(1_765_588_800), "20251213T012000Z");
    }

    #[test]
    fn second_lock_names_the_holder() {
        let d = tempfile::tempdir().unwrap();
        let ws = Workspace::new(d.path());
        let _held = ws.lock().unwrap();
        let e = ws.lock().err().unwrap().to_string();
        assert!(e.contains(&format!("pid {}", std::process::id())), "{e}");
    }
}
