//! The runner ↔ stage contract.
//!
//! The runner writes a [`StageSpec`] as JSON and runs
//! `urbangs-<stage> --spec spec.json`. The stage writes its outputs into
//! `out_dir` (a temporary directory the runner publishes after a clean exit),
//! keeps resumable state in `work_dir`, and appends [`Event`]s as JSON lines
//! to `events` — a file rather than a pipe, so the same contract works for a
//! local child process and a Slurm job on a shared filesystem.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use serde::{Deserialize, Serialize};
use serde_json::Value;

/// One input: a single artifact directory, or — for a stage that consumes a
/// whole fan-out — the list of the items' artifact directories.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum InputRef {
    One(PathBuf),
    Many(Vec<PathBuf>),
}

/// The fan-out item a job was started for (`foreach: partition.blocks`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FanoutItem {
    pub index: usize,
    pub value: Value,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StageSpec {
    /// Stage id in the pipeline (`coarse`).
    pub stage: String,
    /// Executable suffix (`train` for `urbangs-train`).
    pub run: String,
    pub inputs: BTreeMap<String, InputRef>,
    /// Content hashes of the inputs (recorded in the manifest).
    #[serde(default)]
    pub input_hashes: BTreeMap<String, Vec<String>>,
    /// Fully resolved parameters (defaults filled in).
    pub params: Value,
    #[serde(default)]
    pub item: Option<FanoutItem>,
    pub out_dir: PathBuf,
    /// Survives failures; checkpoints go here.
    pub work_dir: PathBuf,
    #[serde(default)]
    pub events: Option<PathBuf>,
    #[serde(default)]
    pub cache_key: Option<String>,
    #[serde(default)]
    pub threads: Option<usize>,
    /// GPU slot assigned by the executor.
    #[serde(default)]
    pub device: Option<usize>,
    /// The record of the run this job belongs to (`<ws>/runs/<run>.json`),
    /// for stages that report on the run (the report). Not part of the
    /// cache key: it says how the inputs were made, not what they are.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run_record: Option<PathBuf>,
}

impl StageSpec {
    pub fn read(path: &Path) -> Result<StageSpec, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        serde_json::from_str(&text)
            .map_err(|e| format!("{}: invalid stage spec: {e}", path.display()))
    }
}

/// A progress event, one JSON object per line:
/// `{"event":"progress","done":1200,"total":30000,"msg":"iter","metrics":{"loss":0.03}}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    Progress {
        done: u64,
        total: u64,
        #[serde(default)]
        msg: String,
        #[serde(default)]
        metrics: BTreeMap<String, f64>,
    },
    Log {
        level: LogLevel,
        msg: String,
    },
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LogLevel {
    Info,
    Warn,
}

/// Writes events to the spec's events file (if any) and mirrors logs on
/// stderr so a stage run by hand is just as informative.
pub struct EventSink {
    file: Option<Mutex<File>>,
}

impl EventSink {
    pub fn open(path: Option<&Path>) -> std::io::Result<EventSink> {
        let file = match path {
            Some(p) => Some(Mutex::new(
                OpenOptions::new().create(true).append(true).open(p)?,
            )),
            None => None,
        };
        Ok(EventSink { file })
    }

    pub fn none() -> EventSink {
        EventSink { file: None }
    }

    pub fn emit(&self, event: &Event) {
        if let Event::Log { level, msg } = event {
            let tag = match level {
                LogLevel::Info => "info",
                LogLevel::Warn => "warning",
            };
            eprintln!("{tag}: {msg}");
        }
        if let Some(f) = &self.file {
            let line = serde_json::to_string(event).expect("event serialises");
            let mut f = f.lock().expect("event file lock");
            // Progress is advisory: a full disk must not kill the stage here.
            let _ = writeln!(f, "{line}");
            let _ = f.flush();
        }
    }

    pub fn progress(&self, done: u64, total: u64, msg: &str, metrics: &[(&str, f64)]) {
        self.emit(&Event::Progress {
            done,
            total,
            msg: msg.to_owned(),
            metrics: metrics.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
        });
    }

    pub fn info(&self, msg: impl Into<String>) {
        self.emit(&Event::Log {
            level: LogLevel::Info,
            msg: msg.into(),
        });
    }

    pub fn warn(&self, msg: impl Into<String>) {
        self.emit(&Event::Log {
            level: LogLevel::Warn,
            msg: msg.into(),
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn progress_event_has_the_documented_shape() {
        let e = Event::Progress {
            done: 1200,
            total: 30000,
            msg: "iter".into(),
            metrics: [("loss".to_string(), 0.03)].into_iter().collect(),
        };
        let json = serde_json::to_string(&e).unwrap();
        assert_eq!(
            json,
            r#"{"event":"progress","done":1200,"total":30000,"msg":"iter","metrics":{"loss":0.03}}"#
        );
        assert_eq!(serde_json::from_str::<Event>(&json).unwrap(), e);
    }

    #[test]
    fn input_refs_are_untagged() {
        let one: InputRef = serde_json::from_str(r#""/a""#).unwrap();
        let many: InputRef = serde_json::from_str(r#"["/a","/b"]"#).unwrap();
        assert_eq!(one, InputRef::One("/a".into()));
        assert_eq!(many, InputRef::Many(vec!["/a".into(), "/b".into()]));
    }
}
