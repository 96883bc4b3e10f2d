//! Finding stage executables and asking them to describe themselves.
//!
//! `urbangs-<run>` is looked up in `$URBANGS_STAGE_PATH` (colon-separated,
//! for tests and development), then next to the running `urbangs`, then on
//! `$PATH`. `--describe` gives inputs, declared outputs and parameter
//! defaults; the blake3 of the binary is part of every cache key, so a
//! rebuilt stage invalidates its artifacts, and so are the versions of the
//! external programs a stage reports under `tools` (COLMAP for `sfm`).

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, anyhow, bail};
use serde::{Deserialize, Serialize};
use serde_json::Value;

#[derive(Clone, Debug, Deserialize)]
pub struct InputInfo {
    pub name: String,
    #[serde(default)]
    pub required: bool,
    #[serde(default)]
    pub help: String,
}

/// One parameter as `--describe` documents it.
#[derive(Clone, Debug, Deserialize)]
pub struct ParamDoc {
    pub name: String,
    pub flag: String,
    #[serde(rename = "type")]
    pub kind: String,
    #[serde(default)]
    pub default: Value,
    #[serde(default)]
    pub choices: Vec<String>,
    #[serde(default)]
    pub env: Option<String>,
    #[serde(default)]
    pub help: String,
}

/// What `urbangs-<stage> --describe` prints.
#[derive(Clone, Debug, Deserialize)]
pub struct Describe {
    #[serde(default)]
    pub stage: String,
    #[serde(default)]
    pub about: String,
    /// Not listed in `urbangs stages` (test doubles).
    #[serde(default)]
    pub hidden: bool,
    #[serde(default)]
    pub param_docs: Vec<ParamDoc>,
    pub output_kind: String,
    pub output_schema: u32,
    #[serde(default)]
    pub inputs: Vec<InputInfo>,
    /// Files every complete output must contain.
    #[serde(default)]
    pub outputs: Vec<String>,
    #[serde(default)]
    pub params: Value,
    #[serde(default)]
    pub version: Option<String>,
    /// External programs the stage drives, name → version.
    #[serde(default)]
    pub tools: BTreeMap<String, String>,
}

/// Identity of an executable for cache keys.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ExeIdentity {
    pub version: String,
    pub blake3: String,
    /// Versions of the external programs it drives (most stages: none).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub tools: BTreeMap<String, String>,
}

#[derive(Clone, Debug)]
pub struct StageInfo {
    pub exe: PathBuf,
    pub identity: ExeIdentity,
    pub describe: Describe,
}

/// Where this installation's stages live: `$URBANGS_STAGE_PATH`, then the
/// folder of the running `urbangs`.
fn own_dirs() -> Vec<PathBuf> {
    let mut dirs = Vec::new();
    if let Some(p) = std::env::var_os("URBANGS_STAGE_PATH") {
        dirs.extend(std::env::split_paths(&p).filter(|d| !d.as_os_str().is_empty()));
    }
    if let Some(d) = std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
    {
        dirs.push(d);
    }
    dirs
}

pub fn search_dirs() -> Vec<PathBuf> {
    let mut dirs = own_dirs();
    if let Some(p) = std::env::var_os("PATH") {
        dirs.extend(std::env::split_paths(&p));
    }
    dirs
}

/// `urbangs-<run>`, if it exists anywhere we look.
pub fn find_executable(run: &str) -> Option<PathBuf> {
    let name = format!("urbangs-{run}");
    search_dirs()
        .into_iter()
        .map(|d| d.join(&name))
        .find(|p| p.is_file())
}

/// The message for a stage whose executable is not built yet.
pub fn not_found_message(stage_id: &str, run: &str) -> String {
    format!(
        "stage '{stage_id}': executable urbangs-{run} not found (looked in $URBANGS_STAGE_PATH, next to urbangs, and on $PATH); build it with `cargo build --release`"
    )
}

/// Describes executables, once per `run` name, and remembers which
/// parameter sets they accepted.
#[derive(Default)]
pub struct StageInfos {
    cache: HashMap<String, Option<StageInfo>>,
    accepted: HashSet<(PathBuf, String)>,
}

impl StageInfos {
    /// `Ok(None)` when the executable does not exist.
    pub fn get(&mut self, run: &str) -> anyhow::Result<Option<StageInfo>> {
        if let Some(i) = self.cache.get(run) {
            return Ok(i.clone());
        }
        let info = match find_executable(run) {
            None => None,
            Some(exe) => Some(describe(&exe)?),
        };
        self.cache.insert(run.to_owned(), info.clone());
        Ok(info)
    }
}

impl StageInfos {
    /// Asks the stage whether it accepts `params` (resolved over its
    /// defaults): `Err` carries the stage's own reason.
    pub fn check_params(&mut self, info: &StageInfo, params: &Value) -> anyhow::Result<()> {
        let json = serde_json::to_string(params)?;
        let key = (info.exe.clone(), json);
        if self.accepted.contains(&key) {
            return Ok(());
        }
        let out = Command::new(&info.exe)
            .arg("--check-params")
            .arg(&key.1)
            .output()
            .with_context(|| format!("cannot run {} --check-params", info.exe.display()))?;
        if !out.status.success() {
            bail!("{}", String::from_utf8_lossy(&out.stderr).trim());
        }
        self.accepted.insert(key);
        Ok(())
    }
}

/// Every stage executable found where stages are looked for (not `$PATH`),
/// described, by name; executables that are not stages are skipped.
pub fn all_stages() -> Vec<StageInfo> {
    let mut found: std::collections::BTreeMap<String, StageInfo> = Default::default();
    for dir in own_dirs() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let Some(run) = name.strip_prefix("urbangs-") else {
                continue;
            };
            if run.contains('.') || found.contains_key(run) || !e.path().is_file() {
                continue;
            }
            if let Ok(info) = describe(&e.path())
                && !info.describe.hidden
            {
                found.insert(run.to_owned(), info);
            }
        }
    }
    found.into_values().collect()
}

fn describe(exe: &Path) -> anyhow::Result<StageInfo> {
    let out = Command::new(exe)
        .arg("--describe")
        .output()
        .with_context(|| format!("cannot run {} --describe", exe.display()))?;
    if !out.status.success() {
        bail!(
            "{} --describe failed ({}): {}",
            exe.display(),
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    let describe: Describe = serde_json::from_slice(&out.stdout).map_err(|e| {
        anyhow!(
            "{} --describe printed something that is not a stage description: {e}",
            exe.display()
        )
    })?;
    let blake3 = urbangs_artifacts::manifest::hash_file(exe)?;
    Ok(StageInfo {
        exe: exe.to_owned(),
        identity: ExeIdentity {
            version: describe.version.clone().unwrap_or_else(|| "unknown".into()),
            blake3,
            tools: describe.tools.clone(),
        },
        describe,
    })
}
