//! `manifest.json`: what an artifact directory is, who made it from what,
//! and the blake3 of every file in it.
//!
//! A directory is a complete artifact exactly when its manifest exists and
//! every file it lists has the listed size and hash. Stages write the
//! manifest last ([`ArtifactWriter::finish`]); readers check kind and schema
//! version before touching anything else ([`Manifest::read_expecting`]).
//!
//! A file can be marked *volatile*: it is listed and hashed like any other
//! (so corruption is still detected), but it is left out of the artifact's
//! content hash. Timings, peak memory and the run a report was made in are
//! volatile; everything else an engine computes must be byte-identical across
//! identical runs, or downstream stages would rerun for nothing.

use std::collections::BTreeMap;
use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_json::Value;

pub const MANIFEST_FILE: &str = "manifest.json";

#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not a valid manifest: {source}")]
    Parse {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error(
        "{dir}: expected an artifact of kind '{expected}', found '{found}' (was the wrong stage output wired here?)"
    )]
    WrongKind {
        dir: PathBuf,
        expected: String,
        found: String,
    },
    #[error(
        "{dir}: artifact '{kind}' has schema version {found}, this build reads version {expected}; rerun the producing stage with this build"
    )]
    WrongSchema {
        dir: PathBuf,
        kind: String,
        expected: u32,
        found: u32,
    },
    #[error(
        "{dir}: file '{file}' listed in the manifest {problem}; the artifact is incomplete or was modified, rerun its stage"
    )]
    Corrupt {
        dir: PathBuf,
        file: String,
        problem: String,
    },
}

/// Who produced an artifact.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Producer {
    /// Stage id in the pipeline (`coarse`), or the executable name when run by hand.
    pub stage: String,
    /// Executable name (`urbangs-train`).
    pub executable: String,
    /// Crate version of the executable.
    pub version: String,
}

#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileEntry {
    /// Path relative to the artifact directory, `/`-separated.
    pub path: String,
    pub size: u64,
    pub blake3: String,
    /// Not part of the content hash (timings and other run-dependent values).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub volatile: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub kind: String,
    pub schema_version: u32,
    pub producer: Producer,
    /// The runner's cache key; `None` for a stage run by hand.
    pub cache_key: Option<String>,
    /// Content hashes of the input artifacts, by input name.
    pub inputs: BTreeMap<String, Vec<String>>,
    /// The fully resolved parameters the stage ran with.
    pub params: Value,
    /// Lists downstream stages may fan out over (`foreach: partition.blocks`).
    #[serde(default)]
    pub lists: BTreeMap<String, Vec<Value>>,
    pub files: Vec<FileEntry>,
    /// blake3 over the sorted file list (paths, sizes, hashes) and the
    /// fan-out lists: identifies the artifact's content independently of
    /// where it was produced (see [`artifact_hash`]).
    pub content_hash: String,
}

impl Manifest {
    pub fn read(dir: &Path) -> Result<Manifest, ManifestError> {
        let path = dir.join(MANIFEST_FILE);
        let text = fs::read_to_string(&path).map_err(|source| ManifestError::Io {
            path: path.clone(),
            source,
        })?;
        serde_json::from_str(&text).map_err(|source| ManifestError::Parse { path, source })
    }

    /// Reads a manifest and refuses a kind or schema version other than the
    /// one the caller understands.
    pub fn read_expecting(
        dir: &Path,
        kind: &str,
        schema_version: u32,
    ) -> Result<Manifest, ManifestError> {
        let m = Manifest::read(dir)?;
        if m.kind != kind {
            return Err(ManifestError::WrongKind {
                dir: dir.to_owned(),
                expected: kind.to_owned(),
                found: m.kind,
            });
        }
        if m.schema_version != schema_version {
            return Err(ManifestError::WrongSchema {
                dir: dir.to_owned(),
                kind: m.kind,
                expected: schema_version,
                found: m.schema_version,
            });
        }
        Ok(m)
    }

    /// Re-hashes every listed file and checks it against the manifest.
    pub fn verify(&self, dir: &Path) -> Result<(), ManifestError> {
        for f in &self.files {
            let path = dir.join(&f.path);
            let meta = fs::metadata(&path).map_err(|_| ManifestError::Corrupt {
                dir: dir.to_owned(),
                file: f.path.clone(),
                problem: "is missing".into(),
            })?;
            if meta.len() != f.size {
                return Err(ManifestError::Corrupt {
                    dir: dir.to_owned(),
                    file: f.path.clone(),
                    problem: format!("has {} bytes, manifest says {}", meta.len(), f.size),
                });
            }
            let hash = hash_file(&path)?;
            if hash != f.blake3 {
                return Err(ManifestError::Corrupt {
                    dir: dir.to_owned(),
                    file: f.path.clone(),
                    problem: "does not match its blake3 hash".into(),
                });
            }
        }
        if artifact_hash(&self.files, &self.lists) != self.content_hash {
            return Err(ManifestError::Corrupt {
                dir: dir.to_owned(),
                file: MANIFEST_FILE.into(),
                problem: "has a content_hash that does not match its files and lists".into(),
            });
        }
        Ok(())
    }

    pub fn write(&self, dir: &Path) -> Result<(), ManifestError> {
        let path = dir.join(MANIFEST_FILE);
        let tmp = dir.join(".manifest.json.tmp");
        let text = serde_json::to_string_pretty(self).expect("manifest serialises");
        fs::write(&tmp, text).map_err(|source| ManifestError::Io {
            path: tmp.clone(),
            source,
        })?;
        fs::rename(&tmp, &path).map_err(|source| ManifestError::Io { path, source })
    }
}

/// blake3 of a file's bytes, hex.
pub fn hash_file(path: &Path) -> Result<String, ManifestError> {
    let io = |source| ManifestError::Io {
        path: path.to_owned(),
        source,
    };
    let mut file = fs::File::open(path).map_err(io)?;
    let mut hasher = blake3::Hasher::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = file.read(&mut buf).map_err(io)?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(hasher.finalize().to_hex().to_string())
}

/// Lists and hashes every regular file under `dir` (except the manifest),
/// sorted by relative path.
pub fn scan_files(dir: &Path) -> Result<Vec<FileEntry>, ManifestError> {
    let mut out = Vec::new();
    scan_into(dir, dir, &mut out)?;
    out.sort_by(|a, b| a.path.cmp(&b.path));
    Ok(out)
}

fn scan_into(root: &Path, dir: &Path, out: &mut Vec<FileEntry>) -> Result<(), ManifestError> {
    let io = |source| ManifestError::Io {
        path: dir.to_owned(),
        source,
    };
    for entry in fs::read_dir(dir).map_err(io)? {
        let entry = entry.map_err(io)?;
        let path = entry.path();
        let ty = entry.file_type().map_err(io)?;
        if ty.is_dir() {
            scan_into(root, &path, out)?;
        } else if ty.is_file() {
            let rel = path
                .strip_prefix(root)
                .expect("scanned path is under root")
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect::<Vec<_>>()
                .join("/");
            if rel == MANIFEST_FILE || rel.starts_with(".manifest") {
                continue;
            }
            let size = entry.metadata().map_err(io)?.len();
            out.push(FileEntry {
                blake3: hash_file(&path)?,
                path: rel,
                size,
                volatile: false,
            });
        }
    }
    Ok(())
}

/// blake3 over a file list, volatile files left out: the artifact's content
/// identity.
pub fn content_hash(files: &[FileEntry]) -> String {
    let mut h = blake3::Hasher::new();
    for f in files.iter().filter(|f| !f.volatile) {
        h.update(f.path.as_bytes());
        h.update(&[0]);
        h.update(&f.size.to_le_bytes());
        h.update(f.blake3.as_bytes());
    }
    h.finalize().to_hex().to_string()
}

/// The content identity of an artifact: [`content_hash`] of its files,
/// extended by its fan-out lists when it has any (two plans with the same
/// files but different block lists must not look identical downstream).
pub fn artifact_hash(files: &[FileEntry], lists: &BTreeMap<String, Vec<Value>>) -> String {
    let files_hash = content_hash(files);
    if lists.is_empty() {
        return files_hash;
    }
    let mut h = blake3::Hasher::new();
    h.update(files_hash.as_bytes());
    h.update(b"\0lists\0");
    h.update(
        serde_json::to_string(lists)
            .expect("lists serialise")
            .as_bytes(),
    );
    h.finalize().to_hex().to_string()
}

/// Finishes an artifact directory: hashes what the stage wrote and writes
/// the manifest last, so a directory without a manifest is never mistaken
/// for a complete artifact.
pub struct ArtifactWriter {
    pub dir: PathBuf,
    pub kind: String,
    pub schema_version: u32,
    pub lists: BTreeMap<String, Vec<Value>>,
    /// Relative paths of the files to mark volatile.
    pub volatile: Vec<String>,
}

impl ArtifactWriter {
    pub fn new(dir: impl Into<PathBuf>, kind: &str, schema_version: u32) -> ArtifactWriter {
        ArtifactWriter {
            dir: dir.into(),
            kind: kind.to_owned(),
            schema_version,
            lists: BTreeMap::new(),
            volatile: Vec::new(),
        }
    }

    pub fn finish(
        self,
        producer: Producer,
        cache_key: Option<String>,
        inputs: BTreeMap<String, Vec<String>>,
        params: Value,
    ) -> Result<Manifest, ManifestError> {
        let mut files = scan_files(&self.dir)?;
        for f in &mut files {
            f.volatile = self.volatile.contains(&f.path);
        }
        let manifest = Manifest {
            kind: self.kind,
            schema_version: self.schema_version,
            producer,
            cache_key,
            inputs,
            params,
            content_hash: artifact_hash(&files, &self.lists),
            lists: self.lists,
            files,
        };
        manifest.write(&self.dir)?;
        Ok(manifest)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn producer() -> Producer {
        Producer {
            stage: "t".into(),
            executable: "urbangs-t".into(),
            version: "0".into(),
        }
    }

    #[test]
    fn manifest_round_trip_and_verify() {
        let dir = tempfile::tempdir().unwrap();
        fs::create_dir(dir.path().join("sub")).unwrap();
        fs::write(dir.path().join("sub/a.bin"), b"hello").unwrap();
        let m = ArtifactWriter::new(dir.path(), "scene", 1)
            .finish(producer(), None, BTreeMap::new(), Value::Null)
            .unwrap();
        assert_eq!(m.files.len(), 1);
        assert_eq!(m.files[0].path, "sub/a.bin");
        let back = Manifest::read_expecting(dir.path(), "scene", 1).unwrap();
        assert_eq!(back, m);
        back.verify(dir.path()).unwrap();

        fs::write(dir.path().join("sub/a.bin"), b"hellO").unwrap();
        let err = back.verify(dir.path()).unwrap_err().to_string();
        assert!(err.contains("sub/a.bin"), "{err}");
    }

    #[test]
    fn lists_are_part_of_the_content_hash() {
        let dir = tempfile::tempdir().unwrap();
        fs::write(dir.path().join("a"), b"x").unwrap();
        let plain = ArtifactWriter::new(dir.path(), "plan", 1)
            .finish(producer(), None, BTreeMap::new(), Value::Null)
            .unwrap();
        assert_eq!(plain.content_hash, content_hash(&plain.files));
        let mut w = ArtifactWriter::new(dir.path(), "plan", 1);
        w.lists
            .insert("blocks".into(), vec![Value::from(0), Value::from(1)]);
        let listed = w
            .finish(producer(), None, BTreeMap::new(), Value::Null)
            .unwrap();
        assert_ne!(listed.content_hash, plain.content_hash);
        listed.verify(dir.path()).unwrap();
        let mut tampered = listed.clone();
        tampered.lists.get_mut("blocks").unwrap().pop();
        let e = tampered.verify(dir.path()).unwrap_err().to_string();
        assert!(e.contains("content_hash"), "{e}");
    }

    #[test]
    fn volatile_files_are_verified_but_not_part_of_the_content_hash() {
        let write = |timing: &[u8]| {
            let dir = tempfile::tempdir().unwrap();
            fs::write(dir.path().join("model.bin"), b"weights").unwrap();
            fs::write(dir.path().join("timings.json"), timing).unwrap();
            let mut w = ArtifactWriter::new(dir.path(), "model", 1);
            w.volatile.push("timings.json".into());
            let m = w
                .finish(producer(), None, BTreeMap::new(), Value::Null)
                .unwrap();
            (dir, m)
        };
        let (a_dir, a) = write(b"{\"wall_s\": 1.5}");
        let (_b_dir, b) = write(b"{\"wall_s\": 2.25}");
        assert_eq!(a.content_hash, b.content_hash);
        assert!(
            a.files
                .iter()
                .any(|f| f.path == "timings.json" && f.volatile)
        );
        assert!(a.files.iter().any(|f| f.path == "model.bin" && !f.volatile));

        // A volatile file is still checked: corruption is not trusted.
        fs::write(a_dir.path().join("timings.json"), b"{\"wall_s\": 9.99}").unwrap();
        let e = a.verify(a_dir.path()).unwrap_err().to_string();
        assert!(e.contains("timings.json"), "{e}");

        // The marker round-trips, and manifests without it still read.
        let text = fs::read_to_string(a_dir.path().join(MANIFEST_FILE)).unwrap();
        assert_eq!(text.matches("\"volatile\": true").count(), 1, "{text}");
        assert_eq!(Manifest::read(a_dir.path()).unwrap(), a);
    }

    #[test]
    fn wrong_kind_and_schema_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        ArtifactWriter::new(dir.path(), "model", 2)
            .finish(producer(), None, BTreeMap::new(), Value::Null)
            .unwrap();
        let e = Manifest::read_expecting(dir.path(), "scene", 2)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("expected an artifact of kind 'scene', found 'model'"),
            "{e}"
        );
        let e = Manifest::read_expecting(dir.path(), "model", 3)
            .unwrap_err()
            .to_string();
        assert!(e.contains("schema version 2"), "{e}");
    }
}
