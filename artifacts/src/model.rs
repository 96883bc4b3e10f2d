//! The `model` artifact: a trained set of Gaussians.
//!
//! Files:
//! * `gaussians.safetensors` — the authoritative copy, our SoA buffers as
//!   f32 tensors `means [N,3]`, `log_scales [N,3]`, `quats [N,4]` (w x y z),
//!   `opacity_logits [N]`, `sh [N,K,3]` (INRIA coefficient order), with
//!   `sh_degree` in the safetensors metadata; loads bit-exact and opens in
//!   Python (`safetensors.numpy.load_file`);
//! * `point_cloud.ply` — the same model in the INRIA 3DGS layout, for
//!   splat viewers and other tools ([`crate::ply`]);
//! * `model.json` — [`ModelInfo`]: counts plus free-form producer info
//!   (iterations, losses, the scene it was trained on).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use serde::{Deserialize, Serialize};
use urbangs_engine::gaussians::Gaussians;

use crate::manifest::{Manifest, ManifestError};
use crate::ply::{PlyError, write_ply};

pub const KIND: &str = "model";
pub const SCHEMA_VERSION: u32 = 1;
pub const GAUSSIANS_FILE: &str = "gaussians.safetensors";
pub const PLY_FILE: &str = "point_cloud.ply";
pub const INFO_FILE: &str = "model.json";

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error(transparent)]
    Manifest(#[from] ManifestError),
    #[error(transparent)]
    Ply(#[from] PlyError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
}

/// Contents of `model.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelInfo {
    pub gaussians: usize,
    pub sh_degree: u32,
    /// Whatever the producer wants to record (iterations, losses, scene).
    #[serde(default)]
    pub info: serde_json::Value,
}

/// Writes the model files into `dir` (the caller finishes the manifest
/// with [`crate::manifest::ArtifactWriter`]).
pub fn write_model(dir: &Path, g: &Gaussians, info: serde_json::Value) -> Result<(), ModelError> {
    g.validate().map_err(|message| ModelError::Invalid {
        path: dir.to_path_buf(),
        message,
    })?;
    let path = dir.join(GAUSSIANS_FILE);
    std::fs::write(&path, encode_gaussians(g)).map_err(|source| ModelError::Io {
        path: path.clone(),
        source,
    })?;
    write_ply(&dir.join(PLY_FILE), g)?;
    let meta = ModelInfo {
        gaussians: g.len(),
        sh_degree: g.sh_degree,
        info,
    };
    let path = dir.join(INFO_FILE);
    let text = serde_json::to_string_pretty(&meta).expect("model info serialises");
    std::fs::write(&path, text).map_err(|source| ModelError::Io { path, source })
}

/// Reads only `model.json` of a published model artifact (kind and schema
/// checked): the Gaussian count without loading the Gaussians.
pub fn read_model_info(dir: &Path) -> Result<ModelInfo, ModelError> {
    Manifest::read_expecting(dir, KIND, SCHEMA_VERSION)?;
    let path = dir.join(INFO_FILE);
    let text = std::fs::read_to_string(&path).map_err(|source| ModelError::Io {
        path: path.clone(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| ModelError::Invalid {
        path,
        message: e.to_string(),
    })
}

/// Refuses Gaussians with NaN or infinite parameters, naming the file and
/// how many rows are bad: a renderer would drop or blacken them without a
/// word, and every number computed from the model would be wrong.
pub fn check_finite(g: &Gaussians, path: &Path) -> Result<(), ModelError> {
    let bad = g.broken_rows();
    if bad.is_empty() {
        return Ok(());
    }
    let shown: Vec<String> = bad.iter().take(5).map(usize::to_string).collect();
    Err(ModelError::Invalid {
        path: path.to_path_buf(),
        message: format!(
            "{} of {} Gaussians have non-finite parameters (or a zero rotation), rows {}{}; \
             the model is broken (did training diverge?), retrain it",
            bad.len(),
            g.len(),
            shown.join(", "),
            if bad.len() > shown.len() { ", ..." } else { "" }
        ),
    })
}

/// Refuses a model without Gaussians, for the stages that render, score or
/// partition it (nothing to see is an error there, not a black picture).
pub fn require_gaussians(g: &Gaussians, path: &Path) -> Result<(), ModelError> {
    if g.is_empty() {
        return Err(ModelError::Invalid {
            path: path.to_path_buf(),
            message: "the model has no Gaussians; there is nothing to render or score".into(),
        });
    }
    Ok(())
}

/// Reads a published model artifact (kind and schema checked; every
/// parameter finite).
pub fn read_model(dir: &Path) -> Result<(Gaussians, ModelInfo), ModelError> {
    let info = read_model_info(dir)?;
    let path = dir.join(INFO_FILE);
    let g = read_gaussians(&dir.join(GAUSSIANS_FILE))?;
    if g.len() != info.gaussians || g.sh_degree != info.sh_degree {
        return Err(ModelError::Invalid {
            path,
            message: format!(
                "says {} Gaussians of SH degree {}, but {GAUSSIANS_FILE} holds {} of degree {}",
                info.gaussians,
                info.sh_degree,
                g.len(),
                g.sh_degree
            ),
        });
    }
    Ok((g, info))
}

/// Reads Gaussians from a model directory, a `gaussians.safetensors` file
/// or an INRIA `.ply` (by extension) — what `urbangs render --model` takes.
/// Every parameter is checked to be finite.
pub fn load_any(path: &Path) -> Result<Gaussians, ModelError> {
    if path.is_dir() {
        return Ok(read_model(path)?.0);
    }
    if !path.exists() {
        return Err(ModelError::Invalid {
            path: path.to_path_buf(),
            message: "no such model: pass a model artifact directory, a gaussians.safetensors file or an INRIA .ply".into(),
        });
    }
    match path.extension().and_then(|e| e.to_str()) {
        Some("ply") => {
            let g = crate::ply::read_ply(path)?;
            check_finite(&g, path)?;
            Ok(g)
        }
        _ => read_gaussians(path),
    }
}

/// The size on disk of the model [`load_any`] reads from `path`: an
/// artifact's [`GAUSSIANS_FILE`], or the file itself.
pub fn model_bytes(path: &Path) -> Result<u64, ModelError> {
    let file = if path.is_dir() {
        path.join(GAUSSIANS_FILE)
    } else {
        path.to_owned()
    };
    let meta = std::fs::metadata(&file).map_err(|source| ModelError::Io { path: file, source })?;
    Ok(meta.len())
}

/// [`load_any`], refusing a model without Gaussians: what the stages that
/// render or score a model take.
pub fn load_renderable(path: &Path) -> Result<Gaussians, ModelError> {
    let g = load_any(path)?;
    require_gaussians(&g, path)?;
    Ok(g)
}

/// Reads a `gaussians.safetensors` file (every parameter finite).
pub fn read_gaussians(path: &Path) -> Result<Gaussians, ModelError> {
    let bytes = std::fs::read(path).map_err(|source| ModelError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let g = decode_gaussians(&bytes, path)?;
    check_finite(&g, path)?;
    Ok(g)
}

/// Safetensors bytes of `g`.
pub fn encode_gaussians(g: &Gaussians) -> Vec<u8> {
    let n = g.len();
    let k = g.coeffs();
    let bufs: [(&str, &Vec<f32>, Vec<usize>); 5] = [
        ("means", &g.means, vec![n, 3]),
        ("log_scales", &g.log_scales, vec![n, 3]),
        ("quats", &g.quats, vec![n, 4]),
        ("opacity_logits", &g.opacity_logits, vec![n]),
        ("sh", &g.sh, vec![n, k, 3]),
    ];
    let bytes: Vec<Vec<u8>> = bufs
        .iter()
        .map(|(_, b, _)| b.iter().flat_map(|v| v.to_le_bytes()).collect())
        .collect();
    let views: Vec<(&str, TensorView<'_>)> = bufs
        .iter()
        .zip(&bytes)
        .map(|((name, _, shape), data)| {
            (
                *name,
                TensorView::new(Dtype::F32, shape.clone(), data).expect("shape matches data"),
            )
        })
        .collect();
    let meta = HashMap::from([
        ("format".to_string(), "urbangs-gaussians".to_string()),
        ("sh_degree".to_string(), g.sh_degree.to_string()),
    ]);
    let bytes = safetensors::serialize(views, Some(meta)).expect("tensors serialise");
    canonical_header(bytes)
}

/// Rewrites the safetensors header with the metadata keys sorted.
/// `safetensors::serialize` takes the metadata as a `HashMap`, whose
/// iteration order is random per process, so the same model could be
/// written as different bytes by two runs (which broke the byte-identical
/// resume check). Data offsets refer to the data section, so only the
/// header changes; it is re-padded with spaces to 8 bytes as the format
/// requires.
fn canonical_header(bytes: Vec<u8>) -> Vec<u8> {
    let n = u64::from_le_bytes(bytes[..8].try_into().expect("8-byte length")) as usize;
    let header: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(&bytes[8..8 + n]).expect("safetensors writes JSON");
    let mut text = String::from("{");
    let mut first = true;
    let mut push = |key: &str, value: String| {
        if !std::mem::take(&mut first) {
            text.push(',');
        }
        text += &serde_json::to_string(key).expect("string serialises");
        text.push(':');
        text += &value;
    };
    if let Some(meta) = header.get("__metadata__").and_then(|m| m.as_object()) {
        let sorted: std::collections::BTreeMap<&String, &serde_json::Value> = meta.iter().collect();
        push(
            "__metadata__",
            serde_json::to_string(&sorted).expect("metadata serialises"),
        );
    }
    // Tensor entries in name order (their offsets do not depend on it).
    let tensors: std::collections::BTreeMap<&String, &serde_json::Value> = header
        .iter()
        .filter(|(k, _)| k.as_str() != "__metadata__")
        .collect();
    for (k, v) in tensors {
        push(k, serde_json::to_string(v).expect("tensor info serialises"));
    }
    text.push('}');
    while text.len() % 8 != 0 {
        text.push(' ');
    }
    let mut out = Vec::with_capacity(8 + text.len() + bytes.len() - 8 - n);
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(text.as_bytes());
    out.extend_from_slice(&bytes[8 + n..]);
    out
}

/// Parses `gaussians.safetensors` bytes (`path` only names the file in errors).
pub fn decode_gaussians(bytes: &[u8], path: &Path) -> Result<Gaussians, ModelError> {
    let invalid = |message: String| ModelError::Invalid {
        path: path.to_path_buf(),
        message,
    };
    let (_, meta) = SafeTensors::read_metadata(bytes)
        .map_err(|e| invalid(format!("not a safetensors file: {e}")))?;
    let degree: u32 = meta
        .metadata()
        .as_ref()
        .and_then(|m| m.get("sh_degree"))
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| invalid("metadata has no numeric 'sh_degree'".into()))?;
    if degree > 3 {
        return Err(invalid(format!("SH degree {degree} is above 3")));
    }
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| invalid(format!("not a safetensors file: {e}")))?;
    let get = |name: &str| -> Result<Vec<f32>, ModelError> {
        let t = st
            .tensor(name)
            .map_err(|e| invalid(format!("tensor '{name}': {e}")))?;
        if t.dtype() != Dtype::F32 {
            return Err(invalid(format!(
                "tensor '{name}' is {:?}, expected F32",
                t.dtype()
            )));
        }
        Ok(t.data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    };
    let g = Gaussians {
        sh_degree: degree,
        means: get("means")?,
        log_scales: get("log_scales")?,
        quats: get("quats")?,
        opacity_logits: get("opacity_logits")?,
        sh: get("sh")?,
    };
    g.validate().map_err(invalid)?;
    Ok(g)
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use crate::manifest::{ArtifactWriter, Producer};

    fn sample(degree: u32) -> Gaussians {
        let mut g = Gaussians::empty(degree);
        let k = urbangs_engine::gaussians::sh_coeffs(degree);
        for i in 0..4 {
            let f = i as f32 * 0.37;
            let sh: Vec<f32> = (0..3 * k).map(|j| f - j as f32 * 1e-3).collect();
            g.push([f, 1.0, -f], [-2.0, f, -1.5], [1.0, f, 0.0, -f], f, &sh);
        }
        g
    }

    #[test]
    fn safetensors_round_trip_is_bit_exact() {
        for d in [0, 3] {
            let g = sample(d);
            let back = decode_gaussians(&encode_gaussians(&g), Path::new("g")).unwrap();
            assert_eq!(back, g);
        }
    }

    #[test]
    fn the_same_model_is_always_the_same_bytes() {
        // Every `HashMap` gets its own random hash keys, so without the
        // canonical header the metadata order varies between these calls.
        let g = sample(3);
        let first = encode_gaussians(&g);
        for _ in 0..20 {
            assert_eq!(encode_gaussians(&g), first);
        }
        let n = u64::from_le_bytes(first[..8].try_into().unwrap()) as usize;
        assert_eq!(n % 8, 0, "header padded to 8 bytes");
        let header = std::str::from_utf8(&first[8..8 + n]).unwrap();
        assert!(
            header.starts_with(r#"{"__metadata__":{"format":"urbangs-gaussians","sh_degree":"3"}"#),
            "{header}"
        );
    }

    #[test]
    fn model_artifact_round_trips_and_carries_a_ply() {
        let dir = tempfile::tempdir().unwrap();
        let g = sample(3);
        write_model(dir.path(), &g, serde_json::json!({"iterations": 7})).unwrap();
        ArtifactWriter::new(dir.path(), KIND, SCHEMA_VERSION)
            .finish(
                Producer {
                    stage: "t".into(),
                    executable: "t".into(),
                    version: "0".into(),
                },
                None,
                BTreeMap::new(),
                serde_json::Value::Null,
            )
            .unwrap();
        let (back, info) = read_model(dir.path()).unwrap();
        assert_eq!(back, g);
        assert_eq!(info.info["iterations"], 7);
        assert_eq!(load_any(&dir.path().join(PLY_FILE)).unwrap(), g);
        assert_eq!(load_any(dir.path()).unwrap(), g);
    }

    #[test]
    fn corrupt_tensors_are_reported() {
        let g = sample(1);
        let mut bytes = encode_gaussians(&g);
        bytes.truncate(bytes.len() - 4);
        let e = decode_gaussians(&bytes, Path::new("m/gaussians.safetensors"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("m/gaussians.safetensors"), "{e}");
    }
}
