//! The `priors` artifact: per-view monocular geometry priors at training
//! resolution, in the engine's conventions, ready for the trainer's
//! `L_n`, `L_dn` and `L_id`.
//!
//! ```text
//! <artifact>/
//!   manifest.json
//!   alignment.json          per-view scale/shift, inliers, residuals, dropped views
//!   depth/<stem>.npy        H×W float32 metric camera z-depth, NaN = invalid
//!   normal/<stem>.npy       H×W×3 float32 unit normals, OpenCV camera frame,
//!                           pointing towards the camera, NaN = invalid
//! ```
//!
//! `<stem>` is the file stem of the view name (`a/DSC_0001.JPG` → `DSC_0001`),
//! as the scene artifact names per-view files.
//! The validity mask is the NaN pattern on disk, so map and mask can never
//! disagree; [`Priors::load_view`] hands it out as boolean masks with
//! invalid values replaced by 0, because a NaN in a buffer multiplied by a
//! zero weight is still NaN and would poison a loss.

use std::fs;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use urbangs_engine::image::ImageF32;
use urbangs_engine::priors::align::{DropReason, ViewFit};
use urbangs_engine::priors::convention::DepthKind;

use crate::manifest::{Manifest, ManifestError};
use crate::npy;

pub mod build;

pub const KIND: &str = "priors";
pub const SCHEMA_VERSION: u32 = 1;
pub const ALIGNMENT_FILE: &str = "alignment.json";

#[derive(Debug, thiserror::Error)]
pub enum PriorsError {
    #[error(transparent)]
    Manifest(#[from] ManifestError),
    #[error(transparent)]
    Npy(#[from] npy::NpyError),
    #[error("{path}: {msg}")]
    Invalid { path: PathBuf, msg: String },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// Alignment and bookkeeping of one view that has at least one prior.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ViewRecord {
    pub name: String,
    pub stem: String,
    pub width: usize,
    pub height: usize,
    /// The depth prior's fit, when the view kept its depth prior.
    pub fit: Option<ViewFit>,
    /// Whether `depth/<stem>.npy` exists.
    pub has_depth: bool,
    /// Whether `normal/<stem>.npy` exists.
    pub has_normal: bool,
    pub valid_depth_pixels: usize,
    pub valid_normal_pixels: usize,
    /// Pixels masked because the source file held NaN/Inf.
    pub non_finite_depth: usize,
    pub non_finite_normal: usize,
    /// Normal pixels masked as zero-length (after conversion and resizing).
    pub zero_normals: usize,
    /// Fraction of valid normals pointing away from the camera (`n · ray > 0`)
    /// after conversion: near 0 for a right orientation parameter, near 1
    /// for a wrong one.
    pub normals_facing_away: Option<f64>,
    /// Median relative difference between the aligned depth and the SfM
    /// depths of the view's correspondences (a sanity figure in depth units).
    pub sfm_median_rel_error: Option<f64>,
}

/// A view that has no depth prior, and why.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DroppedView {
    pub name: String,
    pub reason: DropReason,
    /// The reason in words.
    pub message: String,
}

/// Contents of `alignment.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Alignment {
    pub depth_kind: Option<DepthKind>,
    /// `"inverse-depth"` or `"depth"`: where `y ≈ scale·x + shift` was fitted.
    pub fit_space: Option<String>,
    pub method: Option<String>,
    pub median_scale: Option<f64>,
    pub views_total: usize,
    pub views_with_depth: usize,
    pub views_with_normal: usize,
    pub missing_depth: Vec<String>,
    pub missing_normal: Vec<String>,
    pub views: Vec<ViewRecord>,
    pub dropped: Vec<DroppedView>,
    /// Set when the artifact holds no priors at all, saying why (a dataset
    /// without prior maps): training then runs the self-supervised geometry
    /// terms, and the artifact says so rather than failing the pipeline.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub absent: Option<String>,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> PriorsError + '_ {
    move |source| PriorsError::Io {
        path: path.to_owned(),
        source,
    }
}

/// Writes the files of a `priors` artifact into a stage's output directory
/// (the stage harness writes the manifest afterwards).
pub struct PriorsWriter {
    dir: PathBuf,
}

impl PriorsWriter {
    pub fn new(dir: &Path) -> Result<PriorsWriter, PriorsError> {
        for sub in ["depth", "normal"] {
            let p = dir.join(sub);
            fs::create_dir_all(&p).map_err(io(&p))?;
        }
        Ok(PriorsWriter {
            dir: dir.to_owned(),
        })
    }

    fn path(&self, sub: &str, stem: &str) -> Result<PathBuf, PriorsError> {
        let p = self.dir.join(sub).join(format!("{stem}.npy"));
        if let Some(parent) = p.parent() {
            fs::create_dir_all(parent).map_err(io(parent))?;
        }
        Ok(p)
    }

    /// Writes `depth/<stem>.npy` (1 channel, NaN = invalid).
    pub fn write_depth(&self, stem: &str, depth: &ImageF32) -> Result<(), PriorsError> {
        assert_eq!(depth.channels, 1, "depth maps have one channel");
        let p = self.path("depth", stem)?;
        npy::write_f32(&p, &[depth.height, depth.width], &depth.data)?;
        Ok(())
    }

    /// Writes `normal/<stem>.npy` (3 channels, NaN = invalid).
    pub fn write_normal(&self, stem: &str, normal: &ImageF32) -> Result<(), PriorsError> {
        assert_eq!(normal.channels, 3, "normal maps have three channels");
        let p = self.path("normal", stem)?;
        npy::write_f32(&p, &[normal.height, normal.width, 3], &normal.data)?;
        Ok(())
    }

    pub fn write_alignment(&self, a: &Alignment) -> Result<(), PriorsError> {
        let p = self.dir.join(ALIGNMENT_FILE);
        let text = serde_json::to_string_pretty(a).expect("alignment serialises");
        fs::write(&p, text).map_err(io(&p))
    }
}

/// One view's priors, ready for losses: invalid values are 0 and flagged
/// `false` in the masks.
#[derive(Clone, Debug, PartialEq)]
pub struct PriorView {
    pub depth: Option<ImageF32>,
    pub depth_valid: Vec<bool>,
    pub normal: Option<ImageF32>,
    pub normal_valid: Vec<bool>,
}

/// An opened `priors` artifact.
#[derive(Clone, Debug)]
pub struct Priors {
    pub dir: PathBuf,
    pub manifest: Manifest,
    pub alignment: Alignment,
}

impl Priors {
    /// Opens an artifact, checking kind and schema version.
    pub fn open(dir: &Path) -> Result<Priors, PriorsError> {
        let manifest = Manifest::read_expecting(dir, KIND, SCHEMA_VERSION)?;
        let p = dir.join(ALIGNMENT_FILE);
        let text = fs::read_to_string(&p).map_err(io(&p))?;
        let alignment = serde_json::from_str(&text).map_err(|e| PriorsError::Invalid {
            path: p.clone(),
            msg: format!("not a valid alignment report: {e}"),
        })?;
        Ok(Priors {
            dir: dir.to_owned(),
            manifest,
            alignment,
        })
    }

    pub fn record(&self, name: &str) -> Option<&ViewRecord> {
        self.alignment.views.iter().find(|v| v.name == name)
    }

    /// Loads the priors of view `name`; `None` when the view has none.
    pub fn load_view(&self, name: &str) -> Result<Option<PriorView>, PriorsError> {
        let Some(rec) = self.record(name) else {
            return Ok(None);
        };
        let load = |sub: &str, channels: usize| -> Result<(ImageF32, Vec<bool>), PriorsError> {
            let p = self.dir.join(sub).join(format!("{}.npy", rec.stem));
            let a = npy::read_f32(&p)?;
            let want: Vec<usize> = if channels == 1 {
                vec![rec.height, rec.width]
            } else {
                vec![rec.height, rec.width, channels]
            };
            if a.shape != want {
                return Err(PriorsError::Invalid {
                    path: p,
                    msg: format!("shape {:?}, alignment.json says {want:?}", a.shape),
                });
            }
            let mut img = ImageF32::from_vec(rec.width, rec.height, channels, a.data);
            let mut valid = Vec::with_capacity(rec.width * rec.height);
            for px in img.data.chunks_exact_mut(channels) {
                let ok = px.iter().all(|v| v.is_finite());
                if !ok {
                    px.fill(0.0);
                }
                valid.push(ok);
            }
            Ok((img, valid))
        };
        let (depth, depth_valid) = if rec.has_depth {
            let (d, v) = load("depth", 1)?;
            (Some(d), v)
        } else {
            (None, Vec::new())
        };
        let (normal, normal_valid) = if rec.has_normal {
            let (n, v) = load("normal", 3)?;
            (Some(n), v)
        } else {
            (None, Vec::new())
        };
        Ok(Some(PriorView {
            depth,
            depth_valid,
            normal,
            normal_valid,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::manifest::{ArtifactWriter, Producer};
    use std::collections::BTreeMap;

    fn record(name: &str, w: usize, h: usize) -> ViewRecord {
        ViewRecord {
            name: name.into(),
            stem: name.trim_end_matches(".jpg").into(),
            width: w,
            height: h,
            fit: Some(ViewFit {
                scale: 2.0,
                shift: 0.1,
                points: 50,
                inliers: 45,
                residual_rms: 0.01,
                residual_sigma: 0.01,
            }),
            has_depth: true,
            has_normal: true,
            valid_depth_pixels: 5,
            valid_normal_pixels: 5,
            non_finite_depth: 1,
            non_finite_normal: 0,
            zero_normals: 1,
            normals_facing_away: Some(0.0),
            sfm_median_rel_error: Some(0.01),
        }
    }

    #[test]
    fn write_open_load_round_trip_with_masks() {
        let dir = tempfile::tempdir().unwrap();
        let w = PriorsWriter::new(dir.path()).unwrap();
        let mut d = ImageF32::from_vec(3, 2, 1, vec![1.0, 2.0, f32::NAN, 4.0, 5.0, 6.0]);
        w.write_depth("sub/v0", &d).unwrap();
        let mut n = ImageF32::zeros(3, 2, 3);
        for px in n.data.chunks_exact_mut(3) {
            px.copy_from_slice(&[0.0, 0.0, -1.0]);
        }
        n.data[3..6].fill(f32::NAN);
        w.write_normal("sub/v0", &n).unwrap();
        let mut rec = record("sub/v0.jpg", 3, 2);
        rec.stem = "sub/v0".into();
        let a = Alignment {
            depth_kind: Some(DepthKind::InverseRelative),
            fit_space: Some("inverse-depth".into()),
            method: Some("robust-lstsq".into()),
            median_scale: Some(2.0),
            views_total: 2,
            views_with_depth: 1,
            views_with_normal: 1,
            missing_depth: vec!["v1.jpg".into()],
            missing_normal: vec!["v1.jpg".into()],
            views: vec![rec],
            dropped: vec![DroppedView {
                name: "v1.jpg".into(),
                reason: DropReason::NoPrior,
                message: DropReason::NoPrior.to_string(),
            }],
            absent: None,
        };
        w.write_alignment(&a).unwrap();
        ArtifactWriter::new(dir.path(), KIND, SCHEMA_VERSION)
            .finish(
                Producer {
                    stage: "priors".into(),
                    executable: "urbangs-align-priors".into(),
                    version: "0".into(),
                },
                None,
                BTreeMap::new(),
                serde_json::Value::Null,
            )
            .unwrap();
        let p = Priors::open(dir.path()).unwrap();
        assert_eq!(p.alignment, a);
        let v = p.load_view("sub/v0.jpg").unwrap().unwrap();
        d.data[2] = 0.0;
        assert_eq!(v.depth.unwrap(), d);
        assert_eq!(v.depth_valid, vec![true, true, false, true, true, true]);
        assert_eq!(v.normal_valid, vec![true, false, true, true, true, true]);
        assert_eq!(v.normal.unwrap().pixel(1, 0), &[0.0, 0.0, 0.0]);
        assert!(p.load_view("v1.jpg").unwrap().is_none());
        // The dropped reason serialises with a tag readers can match on.
        let text = fs::read_to_string(dir.path().join(ALIGNMENT_FILE)).unwrap();
        assert!(text.contains("\"reason\": \"no-prior\""), "{text}");
    }

    #[test]
    fn shape_mismatch_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let w = PriorsWriter::new(dir.path()).unwrap();
        w.write_depth("v0", &ImageF32::zeros(4, 4, 1)).unwrap();
        let mut rec = record("v0.jpg", 3, 2);
        rec.has_normal = false;
        let a = Alignment {
            depth_kind: None,
            fit_space: None,
            method: None,
            median_scale: None,
            views_total: 1,
            views_with_depth: 1,
            views_with_normal: 0,
            missing_depth: vec![],
            missing_normal: vec![],
            views: vec![rec],
            dropped: vec![],
            absent: None,
        };
        w.write_alignment(&a).unwrap();
        let p = Priors {
            dir: dir.path().to_owned(),
            manifest: Manifest {
                kind: KIND.into(),
                schema_version: SCHEMA_VERSION,
                producer: Producer {
                    stage: "t".into(),
                    executable: "t".into(),
                    version: "0".into(),
                },
                cache_key: None,
                inputs: BTreeMap::new(),
                params: serde_json::Value::Null,
                lists: BTreeMap::new(),
                files: vec![],
                content_hash: String::new(),
            },
            alignment: a,
        };
        let e = p.load_view("v0.jpg").unwrap_err().to_string();
        assert!(e.contains("v0.npy") && e.contains("[4, 4]"), "{e}");
    }
}
