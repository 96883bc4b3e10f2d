//! The CityGaussian contraction.
//!
//! With the foreground box `[min, max]`, `x' = 2(x − min)/(max − min) − 1`
//! maps the box to `[-1, 1]³`; outside it (`‖x'‖∞ > 1`) the point is pulled
//! in radially, `x' ← (2 − 1/‖x'‖∞)·x'/‖x'‖∞`, so all of space lands in
//! `(-2, 2)³` and the unbounded background takes a bounded share of blocks.
//! (The paper's text says "`[-1, 1]³`"; the formula it cites reaches ±2.)
//!
//! The norm runs over the *contracted axes* only: the ground plane for a
//! two-axis block grid, all three for a grid that also splits the height.
//! Height must not take part in a ground-plane partition: a drone survey's
//! cameras fly in a thin layer far above the scene, so a camera-derived box
//! is only metres high, every surface point lies many box heights below it,
//! and a 3D norm would squash the whole city towards the box centre (a
//! uniform grid would then put nearly every Gaussian in its centre block).

use glam::DVec3;
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Contraction {
    pub aabb_min: [f64; 3],
    pub aabb_max: [f64; 3],
    /// How many leading local axes the norm covers: 2 (ground plane; the
    /// height is only mapped linearly) or 3. Plans written before this field
    /// existed contracted all three.
    #[serde(default = "all_axes")]
    pub axes: usize,
}

fn all_axes() -> usize {
    3
}

impl Contraction {
    /// The contraction of all three axes.
    pub fn new(aabb_min: DVec3, aabb_max: DVec3) -> Contraction {
        Contraction {
            aabb_min: aabb_min.to_array(),
            aabb_max: aabb_max.to_array(),
            axes: 3,
        }
    }

    /// The same box, contracting only the first `axes` (2 or 3) axes.
    pub fn over_axes(self, axes: usize) -> Contraction {
        debug_assert!((2..=3).contains(&axes));
        Contraction { axes, ..self }
    }

    /// The default foreground box, from the camera centres and the local
    /// Gaussian means. Ground axes: around the per-axis median `focus` of
    /// the centres, ± the per-axis median distance of the centres from it;
    /// an axis where that spread is degenerate (one camera, a straight flight
    /// line) takes the Gaussians' robust extent. Height: the robust extent of
    /// the Gaussians whose ground position lies in that box. Aerial cameras
    /// fly in a layer above the scene, so their own heights would leave the
    /// scene outside the box, and the Gaussians outside the foreground (the
    /// sky) would stretch it. With no Gaussians the cameras' heights serve.
    pub fn from_cameras(centres: &[DVec3], means: &[DVec3]) -> Contraction {
        let focus = DVec3::new(
            median(centres.iter().map(|c| c.x)),
            median(centres.iter().map(|c| c.y)),
            median(centres.iter().map(|c| c.z)),
        );
        let spread = DVec3::new(
            median(centres.iter().map(|c| (c.x - focus.x).abs())),
            median(centres.iter().map(|c| (c.y - focus.y).abs())),
            median(centres.iter().map(|c| (c.z - focus.z).abs())),
        );
        let all = robust_bounds(means);
        let scene_size = all.map_or(0.0, |(lo, hi)| (hi - lo).max_element() * 0.5);
        // Nothing has extent (one camera, no Gaussians): a unit scale.
        let largest = match spread.max_element().max(scene_size) {
            l if l > 0.0 => l,
            _ => 1.0,
        };
        // The smallest half-extent an axis may have.
        let floor = 1e-3 * largest;
        let mut lo = focus - spread;
        let mut hi = focus + spread;
        for axis in 0..2 {
            if spread[axis] < floor {
                let (alo, ahi) = all.unwrap_or((focus, focus));
                lo[axis] = alo[axis].min(focus[axis] - floor);
                hi[axis] = ahi[axis].max(focus[axis] + floor);
            }
        }
        let under: Vec<DVec3> = means
            .iter()
            .filter(|p| (0..2).all(|a| p[a] >= lo[a] && p[a] <= hi[a]))
            .copied()
            .collect();
        if let Some((ulo, uhi)) = robust_bounds(&under).or(all) {
            lo.z = ulo.z;
            hi.z = uhi.z;
        }
        if hi.z - lo.z < 2.0 * floor {
            let mid = 0.5 * (lo.z + hi.z);
            lo.z = mid - floor;
            hi.z = mid + floor;
        }
        Contraction::new(lo, hi)
    }

    /// `‖y‖∞` over the contracted axes.
    fn norm(&self, y: DVec3) -> f64 {
        let ground = y.x.abs().max(y.y.abs());
        if self.axes >= 3 {
            ground.max(y.z.abs())
        } else {
            ground
        }
    }

    /// Scales the contracted axes of `y` by `f`; the others stay.
    fn scale_contracted(&self, y: DVec3, f: f64) -> DVec3 {
        if self.axes >= 3 {
            y * f
        } else {
            DVec3::new(y.x * f, y.y * f, y.z)
        }
    }

    pub fn contract(&self, x: DVec3) -> DVec3 {
        let lo = DVec3::from_array(self.aabb_min);
        let hi = DVec3::from_array(self.aabb_max);
        let y = 2.0 * (x - lo) / (hi - lo) - DVec3::ONE;
        let n = self.norm(y);
        if n <= 1.0 {
            y
        } else {
            self.scale_contracted(y, (2.0 - 1.0 / n) / n)
        }
    }

    /// Inverse of [`Contraction::contract`] for `‖y‖∞ < 2`; coordinates at
    /// or beyond ±2 (the open sides of border blocks) lie at infinity and map
    /// to ±∞ on every contracted axis.
    pub fn expand(&self, y: DVec3) -> DVec3 {
        let lo = DVec3::from_array(self.aabb_min);
        let hi = DVec3::from_array(self.aabb_max);
        let n = self.norm(y);
        let linear = if n <= 1.0 {
            y
        } else if n < 2.0 {
            // ‖y‖∞ = 2 − 1/m with m = ‖x'‖∞, and x' is parallel to y on
            // the contracted axes.
            let m = 1.0 / (2.0 - n);
            self.scale_contracted(y, m / n)
        } else if self.axes >= 3 {
            return y.signum() * f64::INFINITY;
        } else {
            // The ground axes lie at infinity; the height is still linear.
            DVec3::new(
                y.x.signum() * f64::INFINITY,
                y.y.signum() * f64::INFINITY,
                y.z,
            )
        };
        lo + (linear + DVec3::ONE) * (hi - lo) * 0.5
    }
}

/// Per-axis 5 % and 95 % quantiles, the robust extent of a point set.
fn robust_bounds(points: &[DVec3]) -> Option<(DVec3, DVec3)> {
    const Q: f64 = 0.05;
    if points.is_empty() {
        return None;
    }
    let mut lo = DVec3::ZERO;
    let mut hi = DVec3::ZERO;
    for axis in 0..3 {
        let mut v: Vec<f64> = points.iter().map(|p| p[axis]).collect();
        v.sort_by(f64::total_cmp);
        let at = |f: f64| v[((v.len() - 1) as f64 * f).round() as usize];
        lo[axis] = at(Q);
        hi[axis] = at(1.0 - Q);
    }
    Some((lo, hi))
}

fn median(values: impl Iterator<Item = f64>) -> f64 {
    let mut v: Vec<f64> = values.collect();
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn foreground_is_linear_background_is_bounded() {
        let c = Contraction::new(DVec3::new(0.0, 0.0, 0.0), DVec3::new(10.0, 4.0, 2.0));
        assert!((c.contract(DVec3::new(5.0, 2.0, 1.0))).length() < 1e-12);
        assert!((c.contract(DVec3::new(10.0, 4.0, 2.0)) - DVec3::ONE).length() < 1e-12);
        let far = c.contract(DVec3::new(1e9, 2.0, 1.0));
        assert!(far.x < 2.0 && far.x > 1.999);
        // Continuous across the box boundary.
        let a = c.contract(DVec3::new(10.0 - 1e-9, 2.0, 1.0));
        let b = c.contract(DVec3::new(10.0 + 1e-9, 2.0, 1.0));
        assert!((a - b).length() < 1e-6);
        // Monotone along a ray from the centre.
        let mut last = 0.0;
        for k in 1..100 {
            let x = c.contract(DVec3::new(5.0 + k as f64, 2.0, 1.0)).x;
            assert!(x > last);
            last = x;
        }
    }

    #[test]
    fn expand_inverts_contract() {
        let box3 = Contraction::new(DVec3::new(-3.0, 0.0, 1.0), DVec3::new(7.0, 4.0, 2.0));
        for c in [box3, box3.over_axes(2)] {
            for p in [
                DVec3::new(0.0, 1.0, 1.5),
                DVec3::new(100.0, -20.0, 3.0),
                DVec3::new(-1e4, 3.0, 1.2),
                DVec3::new(1.0, 2.0, -40.0),
            ] {
                let back = c.expand(c.contract(p));
                assert!(
                    (back - p).length() < 1e-6 * p.length().max(1.0),
                    "{} axes: {p} -> {back}",
                    c.axes
                );
            }
            assert_eq!(c.expand(DVec3::new(2.0, 0.0, 0.0)).x, f64::INFINITY);
        }
        // In the ground plane the height stays finite at infinity.
        let far = box3.over_axes(2).expand(DVec3::new(2.0, 0.0, 0.0));
        assert!((far.z - 1.5).abs() < 1e-12, "{far}");
    }

    #[test]
    fn height_does_not_squash_a_ground_plane_contraction() {
        // A box a few metres high, a point far below it (the ground under
        // survey cameras): in the ground plane its (x, y) stay linear.
        let c = Contraction::new(DVec3::new(-10.0, -10.0, 69.0), DVec3::new(10.0, 10.0, 71.0));
        let below = DVec3::new(5.0, -5.0, 0.0);
        let ground = c.over_axes(2).contract(below);
        assert!((ground.x - 0.5).abs() < 1e-12 && (ground.y + 0.5).abs() < 1e-12);
        // The 3D norm would pull it to the centre: 70 box half-heights down.
        let squashed = c.contract(below);
        assert!(squashed.x.abs() < 0.02, "{squashed}");
        // Outside the ground box the ground axes are still contracted.
        let out = c.over_axes(2).contract(DVec3::new(1e6, 0.0, 0.0));
        assert!(out.x > 1.999 && out.x < 2.0);
    }

    /// A `n × n` grid of points over `[lo, hi]²` at heights cycling
    /// through `heights`.
    fn points(n: usize, lo: f64, hi: f64, heights: &[f64]) -> Vec<DVec3> {
        (0..n * n)
            .map(|k| {
                let t = |i: usize| lo + (hi - lo) * i as f64 / (n - 1) as f64;
                DVec3::new(t(k % n), t(k / n), heights[k % heights.len()])
            })
            .collect()
    }

    #[test]
    fn camera_box_uses_the_scene_on_flat_axes() {
        // Cameras on one line (y = 0), all at 50 m.
        let centres: Vec<DVec3> = (0..5)
            .map(|i| DVec3::new(i as f64 * 10.0, 0.0, 50.0))
            .collect();
        let scene = points(21, -5.0, 45.0, &[0.0, 10.0, 20.0]);
        let c = Contraction::from_cameras(&centres, &scene);
        assert_eq!((c.aabb_min[0], c.aabb_max[0]), (10.0, 30.0));
        // y: the flight line has no spread, so the scene's robust extent.
        assert!(c.aabb_min[1] < -2.0 && c.aabb_max[1] > 42.0, "{c:?}");
        // Height: the scene's, not the cameras' 50 m.
        assert_eq!((c.aabb_min[2], c.aabb_max[2]), (0.0, 20.0));
    }

    #[test]
    fn camera_box_height_covers_the_scene_below_the_flight_layers() {
        // Two survey layers (110 and 150 m) over a scene 0–55 m high with a
        // sky shell far above and below: the cameras' height spread is not
        // degenerate, yet the scene lies below it, and the shell lies
        // outside the ground box.
        let centres: Vec<DVec3> = (0..20)
            .map(|i| {
                let z = if i % 2 == 0 { 110.0 } else { 150.0 };
                DVec3::new((i % 5) as f64 * 10.0, (i / 5) as f64 * 10.0, z)
            })
            .collect();
        let mut means = points(21, 0.0, 40.0, &[0.0, 20.0, 55.0]);
        means.extend(points(11, -3000.0, 3000.0, &[-900.0, 2000.0]));
        let c = Contraction::from_cameras(&centres, &means);
        assert_eq!((c.aabb_min[2], c.aabb_max[2]), (0.0, 55.0), "{c:?}");
        // The ground axes still come from the cameras.
        assert_eq!((c.aabb_min[0], c.aabb_max[0]), (10.0, 30.0));
    }

    #[test]
    fn camera_box_without_gaussians_is_never_flat() {
        let c = Contraction::from_cameras(&[DVec3::new(1.0, 2.0, 3.0)], &[]);
        assert!((0..3).all(|a| c.aabb_max[a] > c.aabb_min[a]), "{c:?}");
    }
}
