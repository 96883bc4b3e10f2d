//! LPIPS(alex, v0.1) weights: built in (`assets/lpips/`, whose README gives
//! their provenance and licence), or from a safetensors file of the same
//! layout. The network itself is `urbangs_engine::metrics::lpips`.

use std::collections::HashMap;
use std::path::Path;

use safetensors::{Dtype, SafeTensors};
use urbangs_engine::metrics::lpips::{AlexLpips, Tensor};

/// Where users put the weights by default, relative to the data directory.
pub const DEFAULT_FILE_NAME: &str = "alexnet_lpips_v0.1.safetensors";

/// The environment variable that names other weights (the metrics stage's
/// `lpips_weights` default).
pub const WEIGHTS_ENV: &str = "URBANGS_LPIPS_WEIGHTS";

#[derive(Debug, thiserror::Error)]
pub enum LpipsWeightsError {
    #[error(
        "{path}: cannot read LPIPS weights ({source}); omit lpips_weights (and {WEIGHTS_ENV}) to use the built-in {DEFAULT_FILE_NAME}"
    )]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {msg}")]
    Invalid { path: String, msg: String },
}

/// The weights shipped with the project, so metrics report LPIPS without a
/// set-up step.
const BUILT_IN: &[u8] = include_bytes!("../assets/lpips/alexnet_lpips_v0.1.safetensors");

/// What the built-in weights are called in messages and notes.
pub const BUILT_IN_NAME: &str = "built-in LPIPS(alex) v0.1 weights";

/// Reads every `F32` tensor of a safetensors file.
pub fn read_f32_tensors(path: &Path) -> Result<HashMap<String, Tensor>, LpipsWeightsError> {
    let p = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| LpipsWeightsError::Io {
        path: p.clone(),
        source,
    })?;
    f32_tensors(&bytes, &p)
}

/// Every `F32` tensor of safetensors `bytes` (`label` names them in errors).
fn f32_tensors(bytes: &[u8], label: &str) -> Result<HashMap<String, Tensor>, LpipsWeightsError> {
    let invalid = |msg: String| LpipsWeightsError::Invalid {
        path: label.to_owned(),
        msg,
    };
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| invalid(format!("not a safetensors file: {e}")))?;
    let mut out = HashMap::new();
    for (name, view) in st.tensors() {
        if view.dtype() != Dtype::F32 {
            return Err(invalid(format!(
                "tensor `{name}` is {:?}; expected F32",
                view.dtype()
            )));
        }
        let data = view
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        out.insert(
            name,
            Tensor {
                shape: view.shape().to_vec(),
                data,
            },
        );
    }
    Ok(out)
}

/// Loads the network; shape and sanity checks are the engine's.
pub fn load_alex_lpips(path: &Path) -> Result<AlexLpips, LpipsWeightsError> {
    network(read_f32_tensors(path)?, &path.display().to_string())
}

/// The network with the built-in weights.
pub fn built_in_alex_lpips() -> Result<AlexLpips, LpipsWeightsError> {
    network(f32_tensors(BUILT_IN, BUILT_IN_NAME)?, BUILT_IN_NAME)
}

/// The network from `weights` when given, else from the built-in weights,
/// and what to call its weights in messages.
pub fn alex_lpips(weights: Option<&Path>) -> Result<(String, AlexLpips), LpipsWeightsError> {
    match weights {
        Some(path) => Ok((path.display().to_string(), load_alex_lpips(path)?)),
        None => Ok((BUILT_IN_NAME.to_owned(), built_in_alex_lpips()?)),
    }
}

fn network(tensors: HashMap<String, Tensor>, label: &str) -> Result<AlexLpips, LpipsWeightsError> {
    AlexLpips::from_tensors(&tensors).map_err(|e| LpipsWeightsError::Invalid {
        path: label.to_owned(),
        msg: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_and_garbage_files_are_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let e = load_alex_lpips(&dir.path().join("none.safetensors")).unwrap_err();
        assert!(e.to_string().contains("built-in"), "{e}");
        let bad = dir.path().join("bad.safetensors");
        std::fs::write(&bad, b"not a tensor file").unwrap();
        assert!(matches!(
            load_alex_lpips(&bad),
            Err(LpipsWeightsError::Invalid { .. })
        ));
    }
}
