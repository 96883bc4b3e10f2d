//! A simulated structure-from-motion result: the sparse point cloud and
//! keypoints COLMAP would hand over, built from the exact scene.
//!
//! Model of a real feature pipeline:
//! * features are born on the surface with a density proportional to its
//!   texture richness ([`Material::richness`](super::texture::Material::richness)):
//!   facades and foliage carry many, asphalt and flat roofs few;
//! * a feature is observed in a training view when it is inside the image,
//!   faces the camera at less than `acos(min_cos)` from the view ray, is not
//!   occluded (exact ray test), and the detector fires (`detect_prob`);
//! * a point is triangulated when it has at least `min_track` observations;
//! * keypoint positions carry isotropic Gaussian noise (`keypoint_noise_px`)
//!   and the triangulated point Gaussian noise (`position_noise_m`), so the
//!   reported reprojection error behaves like a bundle adjustment residual;
//! * every image also carries `unmatched_per_image` keypoints with no 3D
//!   point, as COLMAP's `images.bin` does.

use glam::{DVec2, DVec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::noise::{gaussian, uniform};
use super::scene::Scene;
use crate::camera::Camera;
use crate::image::ImageF32;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SfmParams {
    /// Candidate features per m² on the richest surfaces.
    pub density: f64,
    pub min_track: usize,
    pub detect_prob: f64,
    /// Minimum cosine between the surface normal and the direction to the camera.
    pub min_cos: f64,
    pub position_noise_m: f64,
    pub keypoint_noise_px: f64,
    pub unmatched_per_image: usize,
}

/// One triangulated point.
#[derive(Clone, Debug, PartialEq)]
pub struct SfmPoint {
    /// Reconstructed (noisy) position.
    pub xyz: DVec3,
    /// The exact surface point it was born from.
    pub true_xyz: DVec3,
    /// `(view ordinal among the given cameras, keypoint index in that view)`.
    pub track: Vec<(usize, u32)>,
    /// Mean reprojection error of `xyz` over the track, pixels.
    pub error: f64,
}

/// A keypoint of one view; `point` indexes [`SfmModel::points`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Keypoint {
    pub xy: [f64; 2],
    pub point: Option<usize>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct SfmModel {
    pub points: Vec<SfmPoint>,
    /// Keypoints per view, in the order of the cameras passed to [`simulate`].
    pub keypoints: Vec<Vec<Keypoint>>,
}

/// Simulates SfM over `cams` (the training views), sampling the ground
/// only inside `area`.
pub fn simulate(
    scene: &Scene,
    cams: &[Camera],
    area: (DVec2, DVec2),
    p: &SfmParams,
    seed: u64,
) -> SfmModel {
    let seed = seed ^ 0x5f6d;
    // Candidate features, in a fixed order.
    let mut cands: Vec<(DVec3, DVec3)> = Vec::new();
    for (pi, (patch, prim)) in scene.surface_patches(area).iter().enumerate() {
        let expected = patch.area() * p.density;
        let n = (expected + uniform(seed, &[pi as u64])).floor() as u64;
        let mat = &scene.materials[*prim];
        for k in 0..n {
            let key = [pi as u64, k];
            let (u, v) = (uniform(seed ^ 1, &key), uniform(seed ^ 2, &key));
            let (pt, nrm) = patch.eval(u, v);
            if uniform(seed ^ 3, &key) < mat.richness(&scene.layout, pt, nrm) {
                cands.push((pt, nrm));
            }
        }
    }
    let observed: Vec<Vec<(usize, [f64; 2])>> = cands
        .par_iter()
        .enumerate()
        .map(|(c, &(pt, nrm))| {
            cams.iter()
                .enumerate()
                .filter_map(|(vi, cam)| {
                    let uv = scene.sees(cam, pt, nrm, p.min_cos)?;
                    (uniform(seed ^ 4, &[c as u64, vi as u64]) < p.detect_prob).then_some((vi, uv))
                })
                .collect()
        })
        .collect();

    let mut keypoints: Vec<Vec<Keypoint>> = vec![Vec::new(); cams.len()];
    let mut points = Vec::new();
    for (c, obs) in observed.into_iter().enumerate() {
        if obs.len() < p.min_track {
            continue;
        }
        let id = points.len();
        let g = |axis: u64| gaussian(seed ^ 5, &[c as u64, axis]);
        let true_xyz = cands[c].0;
        let xyz = true_xyz + DVec3::new(g(0), g(1), g(2)) * p.position_noise_m;
        let mut track = Vec::with_capacity(obs.len());
        let mut err = 0.0;
        for (vi, uv) in obs {
            let k = &cams[vi].intrinsics;
            let noisy = |i: usize, limit: u32| {
                let e = gaussian(seed ^ 6, &[c as u64, vi as u64, i as u64]) * p.keypoint_noise_px;
                (uv[i] + e).clamp(0.0, limit as f64 - 1e-6)
            };
            let xy = [noisy(0, k.width), noisy(1, k.height)];
            let (proj, _) = cams[vi]
                .project(xyz)
                .expect("observed points lie in front of the camera");
            err += ((proj[0] - xy[0]).powi(2) + (proj[1] - xy[1]).powi(2)).sqrt();
            track.push((vi, keypoints[vi].len() as u32));
            keypoints[vi].push(Keypoint {
                xy,
                point: Some(id),
            });
        }
        let error = err / track.len() as f64;
        points.push(SfmPoint {
            xyz,
            true_xyz,
            track,
            error,
        });
    }
    for (vi, kps) in keypoints.iter_mut().enumerate() {
        let k = &cams[vi].intrinsics;
        for i in 0..p.unmatched_per_image {
            let key = [vi as u64, i as u64];
            kps.push(Keypoint {
                xy: [
                    uniform(seed ^ 7, &key) * k.width as f64,
                    uniform(seed ^ 8, &key) * k.height as f64,
                ],
                point: None,
            });
        }
    }
    SfmModel { points, keypoints }
}

impl SfmModel {
    /// Adds the colours view `view` shows at its keypoints to `acc`
    /// (one sum per point); call for every view, then [`Self::colours`].
    pub fn accumulate_colours(&self, view: usize, rgb: &ImageF32, acc: &mut [DVec3]) {
        for kp in &self.keypoints[view] {
            if let Some(id) = kp.point {
                let x = (kp.xy[0] as usize).min(rgb.width - 1);
                let y = (kp.xy[1] as usize).min(rgb.height - 1);
                let c = rgb.pixel(x, y);
                acc[id] += DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64);
            }
        }
    }

    /// Mean colour of each point over its track, 8-bit.
    pub fn colours(&self, acc: &[DVec3]) -> Vec<[u8; 3]> {
        self.points
            .iter()
            .zip(acc)
            .map(|(p, s)| {
                let m = *s / p.track.len() as f64;
                [0, 1, 2].map(|i| crate::image::quantise(m[i] as f32))
            })
            .collect()
    }
}
