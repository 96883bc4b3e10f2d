//! Cache keys and the check that a published artifact is usable.
//!
//! key = blake3(stage id, executable identity, canonical resolved params,
//! input content hashes, fan-out item). The identity is the stage's
//! version and binary hash, plus the versions of the external tools it
//! drives when it names any (so the keys of stages without tools are what
//! they were before tools were known). Canonical JSON sorts object keys
//! itself rather than trusting `serde_json`'s map order (a feature flag
//! elsewhere in the dependency tree could turn on insertion order).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use serde_json::Value;
use urbangs_artifacts::manifest::{self, Manifest, ManifestError};
use urbangs_artifacts::protocol::FanoutItem;

use crate::stageinfo::ExeIdentity;

/// Bump when the key recipe changes, so old artifacts are not reused.
const KEY_VERSION: &str = "urbangs-cache-key-v1";
/// Hex digits of the key used in paths (128 bits).
const KEY_LEN: usize = 32;

pub fn canonical_json(v: &Value) -> String {
    let mut out = String::new();
    write_canonical(v, &mut out);
    out
}

fn write_canonical(v: &Value, out: &mut String) {
    match v {
        Value::Object(m) => {
            let mut keys: Vec<&String> = m.keys().collect();
            keys.sort();
            out.push('{');
            for (i, k) in keys.iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                out.push_str(&Value::String((*k).clone()).to_string());
                out.push(':');
                write_canonical(&m[k.as_str()], out);
            }
            out.push('}');
        }
        Value::Array(a) => {
            out.push('[');
            for (i, x) in a.iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                write_canonical(x, out);
            }
            out.push(']');
        }
        scalar => {
            let _ = write!(out, "{scalar}");
        }
    }
}

pub fn cache_key(
    stage_id: &str,
    exe: &ExeIdentity,
    params: &Value,
    input_hashes: &BTreeMap<String, Vec<String>>,
    item: Option<&FanoutItem>,
) -> String {
    let mut exe_doc = serde_json::json!({"version": exe.version, "blake3": exe.blake3});
    if !exe.tools.is_empty() {
        exe_doc["tools"] = serde_json::json!(exe.tools);
    }
    let doc = serde_json::json!({
        "recipe": KEY_VERSION,
        "stage": stage_id,
        "exe": exe_doc,
        "params": params,
        "inputs": input_hashes,
        "item": item.map(|i| serde_json::json!({"index": i.index, "value": i.value})),
    });
    let hex = blake3::hash(canonical_json(&doc).as_bytes()).to_hex();
    hex[..KEY_LEN].to_owned()
}

/// Content hash of a directory (or file) outside the workspace, e.g. a real
/// dataset: the same recipe as an artifact's `content_hash`.
pub fn hash_external(path: &Path) -> Result<String, ManifestError> {
    let meta = std::fs::metadata(path).map_err(|source| ManifestError::Io {
        path: path.to_owned(),
        source,
    })?;
    if meta.is_dir() {
        Ok(manifest::content_hash(&manifest::scan_files(path)?))
    } else {
        manifest::hash_file(path)
    }
}

/// Why a published artifact cannot be used as a cache hit.
#[derive(Debug)]
pub enum Unusable {
    /// Not a complete artifact of this job (another kind, schema or key, a
    /// file missing): the job simply runs again.
    Stale(String),
    /// A file changed after the artifact was published. Never silently
    /// replaced or trusted: the user is told which file, and reruns the
    /// producing stage with `--force`.
    Modified(String),
}

impl std::fmt::Display for Unusable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Unusable::Stale(s) | Unusable::Modified(s) => f.write_str(s),
        }
    }
}

/// Is `dir` a complete, unmodified artifact of this kind and key? Checks
/// kind, schema and every listed file's size, and re-hashes exactly the
/// files whose modification time is later than the manifest's: stages write
/// the manifest last, so a file newer than it was changed after publishing.
/// (Hashing every model on every run would dominate small runs; the stages
/// themselves re-hash the inputs they read.)
pub fn check_published(
    dir: &Path,
    kind: &str,
    schema: u32,
    key: &str,
) -> Result<Manifest, Unusable> {
    let m =
        Manifest::read_expecting(dir, kind, schema).map_err(|e| Unusable::Stale(e.to_string()))?;
    if m.cache_key.as_deref() != Some(key) {
        return Err(Unusable::Stale(format!(
            "{}: manifest cache key {:?} does not match its directory",
            dir.display(),
            m.cache_key
        )));
    }
    let published = std::fs::metadata(dir.join(manifest::MANIFEST_FILE))
        .and_then(|meta| meta.modified())
        .ok();
    let modified = |file: &str, how: String| {
        Unusable::Modified(format!(
            "{}: '{file}' {how} after the artifact was published; \
             rerun its stage with --force to recompute it",
            dir.display()
        ))
    };
    for f in &m.files {
        let path = dir.join(&f.path);
        let meta = match std::fs::metadata(&path) {
            Ok(meta) => meta,
            Err(_) => {
                return Err(Unusable::Stale(format!(
                    "{}: '{}' is missing",
                    dir.display(),
                    f.path
                )));
            }
        };
        if meta.len() != f.size {
            return Err(modified(
                &f.path,
                format!(
                    "has {} bytes where the manifest says {}: it was changed",
                    meta.len(),
                    f.size
                ),
            ));
        }
        let newer = match (meta.modified().ok(), published) {
            (Some(t), Some(p)) => t > p,
            _ => true,
        };
        if newer {
            let hash = manifest::hash_file(&path).map_err(|e| Unusable::Stale(e.to_string()))?;
            if hash != f.blake3 {
                return Err(modified(
                    &f.path,
                    "no longer matches its blake3 hash: it was changed".into(),
                ));
            }
        }
    }
    Ok(m)
}

/// Full verification of a freshly written output before it is published.
pub fn verify_output(
    dir: &Path,
    kind: &str,
    schema: u32,
    key: &str,
    declared: &[String],
) -> Result<Manifest, String> {
    if !dir.join(manifest::MANIFEST_FILE).exists() {
        return Err("the stage exited 0 but wrote no manifest.json".into());
    }
    let m = Manifest::read_expecting(dir, kind, schema).map_err(|e| e.to_string())?;
    if m.cache_key.as_deref() != Some(key) {
        return Err(format!(
            "the manifest's cache key {:?} is not the job's key {key}",
            m.cache_key
        ));
    }
    m.verify(dir).map_err(|e| e.to_string())?;
    let missing: Vec<&str> = declared
        .iter()
        .filter(|f| !dir.join(f).exists())
        .map(String::as_str)
        .collect();
    if !missing.is_empty() {
        return Err(format!(
            "the stage exited 0 but its declared output(s) {} are missing",
            missing.join(", ")
        ));
    }
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn canonical_json_sorts_keys_and_key_depends_on_everything() {
        assert_eq!(
            canonical_json(&json!({"b": [1, {"d": 1, "c": 2}], "a": "x"})),
            r#"{"a":"x","b":[1,{"c":2,"d":1}]}"#
        );
        let exe = ExeIdentity {
            version: "0.1.0".into(),
            blake3: "ab".into(),
            tools: BTreeMap::new(),
        };
        let ins: BTreeMap<String, Vec<String>> = [("in".to_string(), vec!["h".to_string()])].into();
        let base = cache_key("s", &exe, &json!({"p": 1}), &ins, None);
        assert_eq!(base.len(), KEY_LEN);
        assert_eq!(base, cache_key("s", &exe, &json!({"p": 1}), &ins, None));
        assert_ne!(base, cache_key("t", &exe, &json!({"p": 1}), &ins, None));
        assert_ne!(base, cache_key("s", &exe, &json!({"p": 2}), &ins, None));
        let exe2 = ExeIdentity {
            blake3: "cd".into(),
            ..exe.clone()
        };
        assert_ne!(base, cache_key("s", &exe2, &json!({"p": 1}), &ins, None));
        // A stage without tools keeps the key of the recipe before tools.
        let before = serde_json::json!({
            "recipe": KEY_VERSION, "stage": "s",
            "exe": {"version": "0.1.0", "blake3": "ab"},
            "params": {"p": 1}, "inputs": ins, "item": null,
        });
        let hex = blake3::hash(canonical_json(&before).as_bytes()).to_hex();
        assert_eq!(base, hex[..KEY_LEN]);
        let colmap = |v: &str| ExeIdentity {
            tools: [("colmap".to_string(), v.to_string())].into(),
            ..exe.clone()
        };
        let k38 = cache_key("s", &colmap("COLMAP 3.8"), &json!({"p": 1}), &ins, None);
        assert_ne!(base, k38);
        assert_ne!(
            k38,
            cache_key("s", &colmap("COLMAP 3.9"), &json!({"p": 1}), &ins, None)
        );
        assert_ne!(
            base,
            cache_key("s", &exe, &json!({"p": 1}), &BTreeMap::new(), None)
        );
        let item = FanoutItem {
            index: 0,
            value: json!(0),
        };
        assert_ne!(
            base,
            cache_key("s", &exe, &json!({"p": 1}), &ins, Some(&item))
        );
    }
}
