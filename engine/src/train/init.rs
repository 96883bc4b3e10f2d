//! Initial Gaussians and the scene extent, as 3DGS sets them up.
//!
//! From sparse points: one Gaussian per point, colour from the point (SH DC,
//! higher bands zero), isotropic scale `sqrt(mean of the squared distances to
//! the 3 nearest other points)` (3DGS's `distCUDA2`; a k-d tree from `kiddo`
//! finds them), identity rotation and opacity 0.1. Without points: random
//! Gaussians uniformly inside the given bounds with random colours.

use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rand::Rng;
use rayon::prelude::*;

use serde::{Deserialize, Serialize};

use crate::camera::Camera;
use crate::gaussians::{Gaussians, SH_C0, logit, sh_coeffs};

/// 3DGS clamps squared neighbour distances to at least this.
const MIN_DIST2: f64 = 1e-7;

/// Initial opacity of every Gaussian (3DGS: 0.1).
pub const INIT_OPACITY: f32 = 0.1;

fn push_gaussian(g: &mut Gaussians, p: [f32; 3], rgb: [f32; 3], scale: f32) {
    let k = sh_coeffs(g.sh_degree);
    let mut sh = vec![0f32; 3 * k];
    for c in 0..3 {
        sh[c] = (rgb[c] - 0.5) / SH_C0;
    }
    let ls = scale.ln();
    g.push(p, [ls; 3], [1.0, 0.0, 0.0, 0.0], logit(INIT_OPACITY), &sh);
}

/// How a run's first model is made when no model is given.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, clap::Args)]
pub struct InitOptions {
    /// Highest SH degree of the model
    #[arg(long, default_value_t = 3)]
    pub sh_degree: u32,
    /// Random Gaussians when the scene has no sparse points
    #[arg(long, default_value_t = 100_000)]
    pub random_init: usize,
}

impl Default for InitOptions {
    fn default() -> InitOptions {
        crate::config::defaults()
    }
}

impl InitOptions {
    /// One Gaussian per sparse point (`rgb` in 0..=255), or without points
    /// `random_init` random ones inside the box `[lo, hi]` (the camera
    /// bounds), drawn from `seed`.
    pub fn initial_model(
        &self,
        points: &[[f32; 3]],
        rgb: &[[u8; 3]],
        (lo, hi): ([f32; 3], [f32; 3]),
        seed: u64,
    ) -> Gaussians {
        if points.is_empty() {
            let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(seed);
            return random_in_box(self.random_init, lo, hi, self.sh_degree, &mut rng);
        }
        let colors: Vec<[f32; 3]> = rgb.iter().map(|c| c.map(|v| v as f32 / 255.0)).collect();
        from_points(points, &colors, self.sh_degree)
    }
}

/// Per point, `sqrt(mean squared distance to its 3 nearest other points)`
/// (fewer when there are fewer points; 1 for a lone point).
pub fn knn_scales(points: &[[f32; 3]]) -> Vec<f32> {
    if points.len() < 2 {
        return vec![1.0; points.len()];
    }
    let pts: Vec<[f64; 3]> = points.iter().map(|p| p.map(|v| v as f64)).collect();
    let tree =
        ImmutableKdTree::new_from_slice(&pts).expect("a non-empty point set builds a k-d tree");
    let k = 3.min(points.len() - 1);
    let want = NonZeroUsize::new(k + 1).expect("k + 1 > 0");
    pts.par_iter()
        .enumerate()
        .map(|(i, p)| {
            let found = tree
                .query(p)
                .nearest_n::<SquaredEuclidean<f64>>(want)
                .execute();
            // Drop the point itself (or, among duplicates, the farthest hit).
            let mut d2: Vec<f64> = Vec::with_capacity(k);
            let mut skipped = false;
            for r in &found {
                if !skipped && r.item as usize == i {
                    skipped = true;
                    continue;
                }
                d2.push(r.distance);
            }
            d2.truncate(k);
            let mean = d2.iter().sum::<f64>() / d2.len().max(1) as f64;
            mean.max(MIN_DIST2).sqrt() as f32
        })
        .collect()
}

/// One Gaussian per sparse point (`colors` in `[0, 1]`).
pub fn from_points(points: &[[f32; 3]], colors: &[[f32; 3]], sh_degree: u32) -> Gaussians {
    assert_eq!(points.len(), colors.len(), "one colour per point");
    let scales = knn_scales(points);
    let mut g = Gaussians::empty(sh_degree);
    for ((p, c), s) in points.iter().zip(colors).zip(scales) {
        push_gaussian(&mut g, *p, *c, s);
    }
    g
}

/// `count` Gaussians uniformly in the box `[lo, hi]` with random colours and
/// the k-NN scale of the sample (what 3DGS does without SfM points).
pub fn random_in_box<R: Rng>(
    count: usize,
    lo: [f32; 3],
    hi: [f32; 3],
    sh_degree: u32,
    rng: &mut R,
) -> Gaussians {
    let points: Vec<[f32; 3]> = (0..count)
        .map(|_| std::array::from_fn(|a| lo[a] + (hi[a] - lo[a]) * rng.random::<f32>()))
        .collect();
    let colors: Vec<[f32; 3]> = (0..count)
        .map(|_| std::array::from_fn(|_| rng.random::<f32>()))
        .collect();
    from_points(&points, &colors, sh_degree)
}

/// 3DGS's scene extent (`getNerfppNorm`): 1.1 × the largest distance of a
/// camera centre from the centres' mean. Learning rates and densification
/// thresholds scale with it. Never below a tiny positive value, so a single
/// camera still gives usable rates.
pub fn scene_extent(cameras: &[Camera]) -> f64 {
    if cameras.is_empty() {
        return 1.0;
    }
    let centres: Vec<_> = cameras.iter().map(|c| c.pose.center()).collect();
    let mean = centres.iter().fold(glam::DVec3::ZERO, |a, &c| a + c) / centres.len() as f64;
    let radius = centres
        .iter()
        .map(|c| (*c - mean).length())
        .fold(0.0, f64::max);
    if radius > 0.0 { 1.1 * radius } else { 1.0 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Intrinsics, Pose};
    use glam::{DMat3, DVec3};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn knn_scale_of_a_grid_is_the_spacing() {
        let mut pts = Vec::new();
        for x in 0..5 {
            for y in 0..5 {
                pts.push([x as f32 * 0.5, y as f32 * 0.5, 0.0]);
            }
        }
        let s = knn_scales(&pts);
        // An interior point has 4 neighbours at 0.5: the 3 nearest average to 0.25.
        assert!((s[12] - 0.5).abs() < 1e-6, "{}", s[12]);
        // A corner has 2 at 0.5 and one at 0.5·√2.
        let want = ((0.25 + 0.25 + 0.5) / 3.0f64).sqrt() as f32;
        assert!((s[0] - want).abs() < 1e-6);
        // Duplicates are clamped, not zero.
        let d = knn_scales(&[[0.0; 3], [0.0; 3], [0.0; 3], [0.0; 3]]);
        assert!(d.iter().all(|&v| v > 0.0));
    }

    #[test]
    fn gaussians_from_points_follow_3dgs_initialisation() {
        let pts = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let cols = [[1.0, 0.5, 0.0], [0.0; 3], [0.2; 3]];
        let g = from_points(&pts, &cols, 3);
        assert_eq!(g.len(), 3);
        assert!(g.validate().is_ok());
        assert!((g.opacity(0) - 0.1).abs() < 1e-6);
        assert_eq!(&g.quats[0..4], &[1.0, 0.0, 0.0, 0.0]);
        // Colour round-trips through the DC coefficient.
        assert!((g.sh[0] * SH_C0 + 0.5 - 1.0).abs() < 1e-6);
        assert_eq!(g.sh[1] * SH_C0 + 0.5, 0.5);
        assert!(g.sh[3..48].iter().all(|&v| v == 0.0));
        let r = random_in_box(
            50,
            [-1.0; 3],
            [1.0; 3],
            0,
            &mut ChaCha8Rng::seed_from_u64(1),
        );
        assert_eq!(r.len(), 50);
        assert!(r.means.iter().all(|v| (-1.0..=1.0).contains(v)));
    }

    #[test]
    fn extent_is_1_1_times_the_camera_spread() {
        let k = Intrinsics {
            width: 4,
            height: 4,
            fx: 1.0,
            fy: 1.0,
            cx: 2.0,
            cy: 2.0,
        };
        let cam = |c: DVec3| Camera {
            intrinsics: k,
            pose: Pose::from_rotation_translation(DMat3::IDENTITY, -c),
        };
        let cams = [
            cam(DVec3::new(-2.0, 0.0, 0.0)),
            cam(DVec3::new(2.0, 0.0, 0.0)),
        ];
        assert!((scene_extent(&cams) - 2.2).abs() < 1e-12);
        assert_eq!(scene_extent(&cams[..1]), 1.0);
    }
}
