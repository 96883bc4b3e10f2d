//! `sfm.json`, what a reconstruction achieved, every number derived from
//! the kept model (so the same model gives the same bytes), and
//! [`SfmTimings`], the wall time of each phase, which the stage keeps in
//! its volatile timings file.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::SfmError;
use crate::colmap::Model;

pub const SUMMARY_FILE: &str = "sfm.json";

/// A model COLMAP built besides the kept one (photos it could not connect).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OtherModel {
    pub images_registered: usize,
    /// Its images, by name.
    pub images: Vec<String>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SfmSummary {
    /// `COLMAP 3.8 (Commit … without CUDA)`.
    pub colmap_version: String,
    /// The matcher that ran: exhaustive, sequential or spatial.
    pub matcher: String,
    pub cameras: usize,
    pub images_given: usize,
    pub images_registered: usize,
    pub points: usize,
    pub observations: usize,
    /// Over all observations, as COLMAP reports it: each point's mean
    /// error weighted by its track length.
    pub mean_reprojection_error_px: f64,
    /// Observations per point.
    pub mean_track_length: f64,
    /// Photos that are not in the kept model, by name.
    pub left_out: Vec<String>,
    /// Disconnected models besides the kept one, largest first.
    pub other_models: Vec<OtherModel>,
}

/// Seconds per phase.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SfmTimings {
    pub feature_extraction_s: f64,
    pub matching_s: f64,
    pub mapping_s: f64,
}

/// Image names of a model, sorted.
pub fn image_names(model: &Model) -> Vec<String> {
    let mut names: Vec<String> = model.images.values().map(|i| i.name.clone()).collect();
    names.sort();
    names
}

impl SfmSummary {
    /// The counts and errors of `model`; `given` are all the photos.
    pub fn of_model(
        model: &Model,
        given: &[String],
        colmap_version: &str,
        matcher: &str,
        other_models: Vec<OtherModel>,
    ) -> SfmSummary {
        let observations = model.num_observations();
        let weighted: f64 = model
            .points3d
            .values()
            .map(|p| p.error * p.track.len() as f64)
            .sum();
        let registered = image_names(model);
        let left_out = given
            .iter()
            .filter(|g| registered.binary_search(g).is_err())
            .cloned()
            .collect();
        let points = model.points3d.len();
        SfmSummary {
            colmap_version: colmap_version.to_owned(),
            matcher: matcher.to_owned(),
            cameras: model.cameras.len(),
            images_given: given.len(),
            images_registered: registered.len(),
            points,
            observations,
            mean_reprojection_error_px: if observations > 0 {
                weighted / observations as f64
            } else {
                0.0
            },
            mean_track_length: if points > 0 {
                observations as f64 / points as f64
            } else {
                0.0
            },
            left_out,
            other_models,
        }
    }

    pub fn write(&self, dir: &Path) -> Result<(), SfmError> {
        write_json(&dir.join(SUMMARY_FILE), self)
    }

    /// Reads `sfm.json` of an sfm artifact (or of a dataset it made).
    pub fn read(dir: &Path) -> Result<SfmSummary, SfmError> {
        let path = dir.join(SUMMARY_FILE);
        let text = std::fs::read_to_string(&path).map_err(|e| SfmError::io(&path, e))?;
        serde_json::from_str(&text).map_err(|e| SfmError::Input(format!("{}: {e}", path.display())))
    }
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), SfmError> {
    let mut text = serde_json::to_string_pretty(value).expect("summary serialises");
    text.push('\n');
    std::fs::write(path, text).map_err(|e| SfmError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::colmap::{Image, Point3D, TrackElement};

    #[test]
    fn summary_weights_point_errors_by_track_length_and_lists_the_left_out() {
        let mut m = Model::default();
        for (id, name) in [(1, "b.jpg"), (2, "a.jpg")] {
            m.images.insert(
                id,
                Image {
                    id,
                    qvec: [1.0, 0.0, 0.0, 0.0],
                    tvec: [0.0; 3],
                    camera_id: 1,
                    name: name.into(),
                    points2d: vec![],
                },
            );
        }
        let track = |n: u32| {
            (0..n)
                .map(|i| TrackElement {
                    image_id: 1 + i % 2,
                    point2d_idx: i,
                })
                .collect::<Vec<_>>()
        };
        for (id, error, n) in [(1, 0.5, 2), (2, 2.0, 6)] {
            m.points3d.insert(
                id,
                Point3D {
                    id,
                    xyz: [0.0; 3],
                    rgb: [0; 3],
                    error,
                    track: track(n),
                },
            );
        }
        let given: Vec<String> = ["a.jpg", "b.jpg", "c.jpg"].map(String::from).to_vec();
        let s = SfmSummary::of_model(&m, &given, "COLMAP 3.8", "exhaustive", vec![]);
        assert_eq!(s.images_registered, 2);
        assert_eq!(s.left_out, ["c.jpg"]);
        assert_eq!(s.observations, 8);
        assert!((s.mean_reprojection_error_px - (0.5 * 2.0 + 2.0 * 6.0) / 8.0).abs() < 1e-12);
        assert!((s.mean_track_length - 4.0).abs() < 1e-12);

        let d = tempfile::tempdir().unwrap();
        s.write(d.path()).unwrap();
        assert_eq!(SfmSummary::read(d.path()).unwrap(), s);
    }
}
