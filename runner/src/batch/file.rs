//! The batch file: its YAML shape, and the entries it names with their
//! paths resolved and their overrides in the order they apply.
//!
//! ```yaml
//! name: ablation                   # default: the file's stem
//! pipeline: ../pipeline.yaml       # default for entries (default: ./pipeline.yaml)
//! data_root: /data                 # relative dataset paths start here (default: the file's folder)
//! metrics_stage: metrics           # the stage whose metrics.json fills the tables
//! set: {synth.preset: tiny}        # overrides for every entry, `--set` syntax
//! entries:
//!   - name: full
//!   - name: no-dnormal
//!     set: {coarse.w_dnormal: 0, refine.w_dnormal: 0}
//!   - name: building
//!     dataset: {kind: mill19, path: mill19/building-pixsfm}
//!     set: {partition.block_dim: [4, 5]}
//! ```
//! Overrides apply in the order: batch `set`, entry `dataset`, entry `set`,
//! then `--set` from the command line.

use std::fmt;
use std::path::{Path, PathBuf};

use anyhow::{Context, anyhow, bail};
use serde::de::{MapAccess, Visitor};
use serde::{Deserialize, Deserializer};
use serde_json::Value;

use crate::pipeline::Override;

pub const DEFAULT_METRICS_STAGE: &str = "metrics";

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct BatchFile {
    #[serde(default, deserialize_with = "de_opt_name")]
    name: Option<String>,
    #[serde(default)]
    pipeline: Option<PathBuf>,
    #[serde(default)]
    data_root: Option<PathBuf>,
    #[serde(default)]
    metrics_stage: Option<String>,
    #[serde(default)]
    set: Sets,
    entries: Vec<EntryFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct EntryFile {
    #[serde(deserialize_with = "de_name")]
    name: String,
    #[serde(default)]
    pipeline: Option<PathBuf>,
    #[serde(default)]
    dataset: Option<EntryDataset>,
    #[serde(default)]
    set: Sets,
    /// Free text carried into the report (e.g. where a setting comes from).
    #[serde(default)]
    note: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct EntryDataset {
    #[serde(default)]
    kind: Option<String>,
    #[serde(default)]
    path: Option<PathBuf>,
}

/// A `set:` mapping, `STAGE.PARAM: value`, in file order.
#[derive(Debug, Default)]
struct Sets(Vec<Override>);

impl<'de> Deserialize<'de> for Sets {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Sets;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a mapping of overrides like `coarse.w_dnormal: 0`")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Sets, A::Error> {
                let mut out: Vec<Override> = Vec::new();
                while let Some(key) = map.next_key::<String>()? {
                    let path: Vec<String> = key.trim().split('.').map(str::to_owned).collect();
                    if path.len() < 2 || path.iter().any(String::is_empty) {
                        return Err(serde::de::Error::custom(format!(
                            "override key '{key}' must be SECTION.NAME, e.g. coarse.w_dnormal"
                        )));
                    }
                    if out.iter().any(|o| o.path == path) {
                        return Err(serde::de::Error::custom(format!(
                            "override '{key}' is given twice"
                        )));
                    }
                    let value: Value = map.next_value()?;
                    out.push(Override { path, value });
                }
                Ok(Sets(out))
            }
        }
        d.deserialize_map(V)
    }
}

fn check_name(s: &str) -> Result<(), String> {
    if s.is_empty()
        || !s
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.' | '+'))
        || s.starts_with('.')
    {
        return Err(format!(
            "name '{s}' must be non-empty and use only letters, digits, '-', '_', '.', '+' (it names files)"
        ));
    }
    Ok(())
}

fn de_name<'de, D: Deserializer<'de>>(d: D) -> Result<String, D::Error> {
    let s = String::deserialize(d)?;
    check_name(&s).map_err(serde::de::Error::custom)?;
    Ok(s)
}

fn de_opt_name<'de, D: Deserializer<'de>>(d: D) -> Result<Option<String>, D::Error> {
    de_name(d).map(Some)
}

/// One entry, with its paths resolved and its overrides in order.
#[derive(Clone, Debug)]
pub struct Entry {
    pub name: String,
    pub pipeline: PathBuf,
    pub overrides: Vec<Override>,
    pub note: Option<String>,
}

#[derive(Clone, Debug)]
pub struct Batch {
    pub path: PathBuf,
    pub name: String,
    pub metrics_stage: String,
    pub entries: Vec<Entry>,
}

impl Override {
    /// `key=value` as `--set` takes it (value in JSON, which is YAML).
    pub fn display(&self) -> String {
        format!("{}={}", self.path.join("."), self.value)
    }
}

impl Batch {
    pub fn load(path: &Path, data_root: Option<&Path>) -> anyhow::Result<Batch> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read batch file {}", path.display()))?;
        Batch::parse(&text, path, data_root)
    }

    /// `data_root` (the command line's) wins over the file's.
    pub fn parse(text: &str, path: &Path, data_root: Option<&Path>) -> anyhow::Result<Batch> {
        // yaml_serde's message carries "at line L column C".
        let file: BatchFile =
            yaml_serde::from_str(text).map_err(|e| anyhow!("{}: {e}", path.display()))?;
        if file.entries.is_empty() {
            bail!("{}: `entries:` is empty", path.display());
        }
        let dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let cwd = std::env::current_dir().context("the current directory")?;
        let dir = cwd.join(dir);
        let root = match data_root {
            Some(r) => cwd.join(r),
            None => file
                .data_root
                .as_ref()
                .map_or_else(|| dir.clone(), |r| dir.join(r)),
        };
        let default_pipeline = file
            .pipeline
            .as_ref()
            .map_or_else(|| cwd.join("pipeline.yaml"), |p| dir.join(p));
        let mut entries: Vec<Entry> = Vec::with_capacity(file.entries.len());
        for (i, e) in file.entries.into_iter().enumerate() {
            if let Some(j) = entries.iter().position(|x| x.name == e.name) {
                bail!(
                    "{}: entry '{}' is defined twice (entries {} and {}); names label rows and records",
                    path.display(),
                    e.name,
                    j + 1,
                    i + 1
                );
            }
            let mut overrides = file.set.0.clone();
            if let Some(ds) = e.dataset {
                if let Some(k) = ds.kind {
                    overrides.push(Override {
                        path: vec!["dataset".into(), "kind".into()],
                        value: Value::String(k),
                    });
                }
                if let Some(p) = ds.path {
                    overrides.push(Override {
                        path: vec!["dataset".into(), "path".into()],
                        value: Value::String(root.join(p).display().to_string()),
                    });
                }
            }
            overrides.extend(e.set.0);
            entries.push(Entry {
                name: e.name,
                pipeline: e
                    .pipeline
                    .map_or_else(|| default_pipeline.clone(), |p| dir.join(p)),
                overrides,
                note: e.note,
            });
        }
        let name = match file.name {
            Some(n) => n,
            None => {
                let stem = path
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default();
                check_name(&stem).map_err(|e| {
                    anyhow!(
                        "{}: the batch is named after its file, but its {e}; set `name:`",
                        path.display()
                    )
                })?;
                stem
            }
        };
        Ok(Batch {
            path: path.to_owned(),
            name,
            metrics_stage: file
                .metrics_stage
                .unwrap_or_else(|| DEFAULT_METRICS_STAGE.into()),
            entries,
        })
    }
}
/// The entries `--only` selects, or an error naming the unknown ones.
pub fn select<'a>(batch: &'a Batch, only: &[String]) -> anyhow::Result<Vec<&'a Entry>> {
    if only.is_empty() {
        return Ok(batch.entries.iter().collect());
    }
    for o in only {
        if !batch.entries.iter().any(|e| &e.name == o) {
            bail!(
                "--only {o}: {} has no entry '{o}' (entries: {})",
                batch.path.display(),
                batch
                    .entries
                    .iter()
                    .map(|e| e.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
    }
    Ok(batch
        .entries
        .iter()
        .filter(|e| only.contains(&e.name))
        .collect())
}
#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> anyhow::Result<Batch> {
        Batch::parse(text, Path::new("/b/ablation.yaml"), None)
    }

    #[test]
    fn overrides_keep_their_order_and_paths_resolve() {
        let b = parse(
            "pipeline: ../pipeline.yaml\ndata_root: /data\nset: {synth.preset: tiny}\nentries:\n  - name: a\n  - name: b\n    dataset: {kind: colmap, path: x/y}\n    set: {coarse.w_dnormal: 0, partition.block_dim: [2, 2]}\n",
        )
        .unwrap();
        assert_eq!(b.name, "ablation");
        assert_eq!(b.metrics_stage, "metrics");
        assert_eq!(b.entries[0].pipeline, Path::new("/b/../pipeline.yaml"));
        let shown: Vec<String> = b.entries[1]
            .overrides
            .iter()
            .map(Override::display)
            .collect();
        assert_eq!(
            shown,
            [
                "synth.preset=\"tiny\"",
                "dataset.kind=\"colmap\"",
                "dataset.path=\"/data/x/y\"",
                "coarse.w_dnormal=0",
                "partition.block_dim=[2,2]"
            ]
        );
    }

    #[test]
    fn malformed_files_say_where() {
        let e = parse("entries:\n  - name: a\n    sett: {}\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("unknown field `sett`") && e.contains("line 3"),
            "{e}"
        );
        let e = parse("entries:\n  - name: a\n    set: {coarse: 0}\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("must be SECTION.NAME") && e.contains("line 3"),
            "{e}"
        );
        let e = parse("entries:\n  - name: 'a b'\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("only letters") && e.contains("line 2"), "{e}");
        let e = parse("entries:\n  - name: a\n  - name: a\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("'a' is defined twice (entries 1 and 2)"), "{e}");
        let e = parse("entries: []\n").unwrap_err().to_string();
        assert!(e.contains("`entries:` is empty"), "{e}");
        let e = parse("name: x\n").unwrap_err().to_string();
        assert!(e.contains("missing field `entries`"), "{e}");
    }
}
