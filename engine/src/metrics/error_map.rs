//! Where the geometry scores are lost, as numbers and as a picture.
//!
//! [`MissBands`] splits the prediction points that miss the ground truth
//! (nearest GT point at `d ≥ dTau`) by how far they miss: just outside the
//! threshold (a thick or offset surface) or many `dTau` away (floaters,
//! surfaces where there is none). [`top_down`] draws both clouds from
//! above, in the plane orthogonal to the scene's up vector: the left
//! panel is the prediction (grey where it hits, red where it misses
//! precision), the right one the ground truth (grey where the prediction
//! covers it, blue where recall misses it). Each picture cell's colour is
//! the share of its points that miss, so a ring of floaters around a city
//! or an unreconstructed roof stands out at once.

use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::geometry::{BidirectionalDistances, Point};
use crate::image::ImageF32;

/// Shares of all prediction points by their distance `d` to the nearest
/// GT point, in units of `dTau`: `1 ≤ d/dTau < 2`, `2–4`, `4–10`, `≥ 10`.
/// Their sum is `1 − precision`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MissBands {
    pub within_2: f64,
    pub within_4: f64,
    pub within_10: f64,
    pub beyond_10: f64,
}

impl MissBands {
    /// The bands of `pred_to_gt` distances at threshold `dtau`.
    pub fn of(pred_to_gt: &[f64], dtau: f64) -> MissBands {
        let mut b = MissBands::default();
        for &d in pred_to_gt {
            let r = d / dtau;
            if r < 1.0 {
                continue;
            }
            *match r {
                r if r < 2.0 => &mut b.within_2,
                r if r < 4.0 => &mut b.within_4,
                r if r < 10.0 => &mut b.within_10,
                _ => &mut b.beyond_10,
            } += 1.0;
        }
        let n = pred_to_gt.len().max(1) as f64;
        for v in [
            &mut b.within_2,
            &mut b.within_4,
            &mut b.within_10,
            &mut b.beyond_10,
        ] {
            *v /= n;
        }
        b
    }
}

/// The scored clouds of one evaluation, after crop and downsampling.
#[derive(Clone, Debug)]
pub struct ScoredClouds {
    pub pred: Vec<Point>,
    pub gt: Vec<Point>,
    pub distances: BidirectionalDistances,
    pub dtau: f64,
}

/// Two panels side by side, about `width` pixels each along the longer
/// side of the clouds' extent, in cells of at least `1.5 dTau` (see the
/// module documentation). `up` need not be
/// unit length; `None` when both clouds are empty or `up` is zero.
pub fn top_down(clouds: &ScoredClouds, up: DVec3, width: usize) -> Option<ImageF32> {
    let up = up.try_normalize()?;
    // The world axis least along `up`, made orthogonal to it, points right;
    // e2 = up × e1 points up the picture, so it is seen from above, not
    // mirrored (for z up: x right, y up).
    let axis = if up.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
    let e1 = (axis - axis.dot(up) * up).normalize();
    let e2 = up.cross(e1);
    let plane = |p: &Point| {
        let v = DVec3::from_array(*p);
        (v.dot(e1), v.dot(e2))
    };
    let all = clouds.pred.iter().chain(&clouds.gt).map(plane);
    let (mut lo, mut hi) = ((f64::MAX, f64::MAX), (f64::MIN, f64::MIN));
    for (a, b) in all {
        lo = (lo.0.min(a), lo.1.min(b));
        hi = (hi.0.max(a), hi.1.max(b));
    }
    if lo.0 > hi.0 {
        return None;
    }
    let span = (hi.0 - lo.0).max(hi.1 - lo.1).max(f64::MIN_POSITIVE);
    let width = width.max(8);
    // A cell holds a few points of the dTau/2-downsampled clouds, so shares
    // are shares and not single dots; cells are then drawn `zoom` pixels
    // wide to fill about `width`.
    let cell = (span / (width - 1) as f64).max(1.5 * clouds.dtau);
    let gw = ((hi.0 - lo.0) / cell) as usize + 1;
    let gh = ((hi.1 - lo.1) / cell) as usize + 1;
    let zoom = (width / gw.max(gh)).max(1);
    let (pw, ph) = (gw * zoom, gh * zoom);
    let gap = (pw / 40).max(4);
    let mut img = ImageF32::zeros(2 * pw + gap, ph, 3);
    img.data.fill(1.0);
    let mut panel = |points: &[Point], dist: &[f64], miss: [f32; 3], x0: usize| {
        let mut hits = vec![0u32; gw * gh];
        let mut misses = vec![0u32; gw * gh];
        for (p, &d) in points.iter().zip(dist) {
            let (a, b) = plane(p);
            let x = (((a - lo.0) / cell) as usize).min(gw - 1);
            // Image rows grow downwards, e2 upwards.
            let y = gh - 1 - (((b - lo.1) / cell) as usize).min(gh - 1);
            if d < clouds.dtau {
                hits[y * gw + x] += 1;
            } else {
                misses[y * gw + x] += 1;
            }
        }
        for y in 0..ph {
            for x in 0..pw {
                let c = (y / zoom) * gw + x / zoom;
                let (h, m) = (hits[c], misses[c]);
                if h + m == 0 {
                    continue;
                }
                let share = m as f32 / (h + m) as f32;
                const HIT: f32 = 0.55;
                let at = (y * img.width + x0 + x) * 3;
                for (ch, &target) in miss.iter().enumerate() {
                    img.data[at + ch] = HIT + share * (target - HIT);
                }
            }
        }
    };
    panel(
        &clouds.pred,
        &clouds.distances.pred_to_gt,
        [0.85, 0.1, 0.1],
        0,
    );
    panel(
        &clouds.gt,
        &clouds.distances.gt_to_pred,
        [0.1, 0.25, 0.9],
        pw + gap,
    );
    Some(img)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bands_split_the_misses_and_sum_to_one_minus_precision() {
        let d = [0.1, 0.5, 1.0, 1.5, 3.0, 9.9, 10.0, 50.0, 0.99, 0.2];
        let b = MissBands::of(&d, 1.0);
        assert_eq!(b.within_2, 0.2);
        assert_eq!(b.within_4, 0.1);
        assert_eq!(b.within_10, 0.1);
        assert_eq!(b.beyond_10, 0.2);
        let precision = d.iter().filter(|&&x| x < 1.0).count() as f64 / d.len() as f64;
        let sum = b.within_2 + b.within_4 + b.within_10 + b.beyond_10;
        assert!((sum - (1.0 - precision)).abs() < 1e-12);
    }

    /// A floater east of a ground patch shows red in the left panel at
    /// its place, seen from above (east to the right for up = +z), and the
    /// GT the prediction missed shows blue in the right panel.
    #[test]
    fn the_map_puts_misses_where_they_are() {
        let mut pred = Vec::new();
        let mut gt = Vec::new();
        for i in 0..10 {
            for j in 0..10 {
                gt.push([i as f64, j as f64, 0.0]);
                if i < 5 {
                    pred.push([i as f64, j as f64, 0.0]);
                }
            }
        }
        pred.push([9.0, 5.0, 8.0]);
        let pred_to_gt: Vec<f64> = pred.iter().map(|p| p[2]).collect();
        let gt_to_pred: Vec<f64> = gt
            .iter()
            .map(|p| if p[0] < 5.0 { 0.0 } else { 5.0 })
            .collect();
        let clouds = ScoredClouds {
            pred,
            gt,
            distances: BidirectionalDistances {
                pred_to_gt,
                gt_to_pred,
            },
            dtau: 0.5,
        };
        let img = top_down(&clouds, DVec3::Z, 10).expect("non-empty");
        assert_eq!(img.height, 10);
        let px = |x: usize, y: usize| {
            let at = (y * img.width + x) * 3;
            [img.data[at], img.data[at + 1], img.data[at + 2]]
        };
        let red = |c: [f32; 3]| c[0] > 0.7 && c[1] < 0.3;
        let blue = |c: [f32; 3]| c[2] > 0.7 && c[0] < 0.3;
        let grey = |c: [f32; 3]| (c[0] - 0.55).abs() < 1e-6 && (c[2] - 0.55).abs() < 1e-6;
        // x = 9 is the panel's last column; y = 5 is row 10 − 1 − 5.
        let reds: Vec<(usize, usize)> = (0..img.height)
            .flat_map(|y| (0..10).map(move |x| (x, y)))
            .filter(|&(x, y)| red(px(x, y)))
            .collect();
        assert_eq!(reds, [(9, 4)], "the floater's cell");
        let greys = (0..img.height)
            .flat_map(|y| (0..10).map(move |x| (x, y)))
            .filter(|&(x, y)| grey(px(x, y)))
            .count();
        assert_eq!(greys, 50, "one cell per hit in the west half");
        let x0 = img.width - 10;
        let blues = (0..img.height)
            .flat_map(|y| (x0..img.width).map(move |x| (x, y)))
            .filter(|&(x, y)| blue(px(x, y)))
            .count();
        assert_eq!(blues, 50);
        assert!(top_down(&clouds, DVec3::ZERO, 10).is_none());
    }
}
