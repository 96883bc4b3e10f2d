//! The sky as Gaussians on a sphere far beyond the scene (what city-scale
//! 3DGS systems do for outdoor captures): without them nothing in the model
//! can explain the pixels that see the sky, so they stay the background
//! colour and an aerial view with a skyline scores far below one without.
//!
//! * [`SkySphere::around`]: the sphere, centred on the mean camera centre,
//!   with a radius `factor ×` the farthest camera or the 95th-percentile
//!   sparse point from it — far enough that the parallax between the
//!   cameras is small, so each Gaussian stands for one sky direction.
//! * [`sky_gaussians`]: directions on a Fibonacci lattice whose spacing is
//!   `spacing_px` pixels of the median training camera; a direction is kept
//!   if some training view sees it, coloured with the mean of those pixels.
//!   Where depth priors exist, only pixels the prior marks as sky (inverse
//!   depth ≤ 0) count, and a direction seen only through scene pixels is
//!   dropped (the scene hides it from every view). Each Gaussian is a flat
//!   disc tangent to the sphere (normal = radial, so depth, D-Normal and
//!   the flattening loss agree with it), of radius ≈ 0.6 × the lattice
//!   spacing so neighbours overlap into a closed surface.
//!   Directions no training view sees at all can be filled
//!   ([`SkyLayout::fill_deg`]): each takes the colour of the nearest kept
//!   direction within that angle. Training never sees them, so they cost
//!   nothing there; they give a novel view that looks past every training
//!   frustum (the tiny city's held-out orbit view) a sky instead of the
//!   background colour.
//! * [`sky_share`]: how much of the views the priors call sky (what the
//!   trainer's `auto` mode decides on).
//!
//! The trainer keeps these Gaussians out of the oversize pruning of density
//! control ([`BackgroundSphere`]), which would otherwise delete every one
//! of them at the first opacity reset: they are huge in world units by
//! construction.

use glam::{DVec3, Quat, Vec3};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use serde::{Deserialize, Serialize};

use super::trainer::TrainView;
use crate::camera::Camera;
use crate::densify::BackgroundSphere;
use crate::gaussians::{Gaussians, SH_C0, logit, sh_coeffs};
use crate::loss::inverse_depth::prior_is_valid;

/// Centre and radius of the sky sphere (world units).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SkySphere {
    pub centre: DVec3,
    pub radius: f64,
}

impl SkySphere {
    /// The sphere around the cameras: radius `factor ×` the largest of the
    /// camera distances and the 95th-percentile point distance from the
    /// mean camera centre (outlying SfM points do not inflate it).
    pub fn around(cameras: &[Camera], points: &[[f32; 3]], factor: f64) -> SkySphere {
        let centres: Vec<DVec3> = cameras.iter().map(|c| c.pose.center()).collect();
        let centre = if centres.is_empty() {
            DVec3::ZERO
        } else {
            centres.iter().fold(DVec3::ZERO, |a, &c| a + c) / centres.len() as f64
        };
        let cam = centres
            .iter()
            .map(|c| (*c - centre).length())
            .fold(0.0, f64::max);
        let mut d: Vec<f64> = points
            .iter()
            .map(|p| (DVec3::from_array(p.map(|v| v as f64)) - centre).length())
            .collect();
        d.sort_by(f64::total_cmp);
        let pts = d.get((d.len() * 95) / 100).copied().unwrap_or(0.0);
        let r = cam.max(pts);
        SkySphere {
            centre,
            radius: factor * if r > 0.0 { r } else { 1.0 },
        }
    }

    /// What density control must leave alone: everything beyond half the
    /// radius (sky Gaussians may drift inwards a little while training).
    pub fn background(&self) -> BackgroundSphere {
        BackgroundSphere {
            centre: self.centre.as_vec3().to_array(),
            radius: (0.5 * self.radius) as f32,
        }
    }
}

/// How the sky Gaussians are laid out.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, clap::Args)]
pub struct SkyLayout {
    /// Spacing of the sky Gaussians, in pixels of the median training camera
    #[arg(long = "sky-spacing-px", id = "sky_spacing_px", default_value_t = 4.0)]
    #[serde(rename = "sky_spacing_px")]
    pub spacing_px: f64,
    /// Initial opacity of the sky Gaussians
    // Higher than the scene's 0.1: the sky should be opaque from the start
    // so the scene is not fitted to a black sky.
    #[arg(long = "sky-opacity", id = "sky_opacity", default_value_t = 0.5)]
    #[serde(rename = "sky_opacity")]
    pub opacity: f32,
    /// At most this many sky Gaussians
    // The lattice is thinned evenly beyond it.
    #[arg(
        long = "sky-max-gaussians",
        id = "sky_max_gaussians",
        default_value_t = 100_000
    )]
    #[serde(rename = "sky_max_gaussians")]
    pub max_gaussians: usize,
    /// Sky directions no training view sees take the nearest seen sky colour within this angle, in degrees (0: none)
    #[arg(long = "sky-fill-deg", id = "sky_fill_deg", default_value_t = 0.0)]
    #[serde(rename = "sky_fill_deg")]
    pub fill_deg: f64,
}

impl Default for SkyLayout {
    fn default() -> SkyLayout {
        crate::config::defaults()
    }
}

/// Whether a run starts with sky Gaussians.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SkyMode {
    /// When the depth priors mark enough pixels as sky ([`AUTO_SKY_SHARE`]).
    Auto,
    On,
    Off,
}

crate::named_enum!(SkyMode, "sky mode", {
    Auto => "auto",
    On => "on",
    Off => "off",
});

/// `auto` adds a sky above this share of sky pixels: a few stray invalid
/// prior pixels are not a sky.
pub const AUTO_SKY_SHARE: f64 = 0.005;

/// The sky parameters of a training run.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, clap::Args)]
pub struct SkyOptions {
    /// Sky Gaussians on a sphere beyond the scene (coarse mode): auto (when the depth priors mark sky pixels), on or off
    #[arg(long = "sky", id = "sky", value_enum, default_value_t = SkyMode::Auto)]
    #[serde(rename = "sky")]
    pub mode: SkyMode,
    /// Sky sphere radius as a multiple of the farthest camera / 95th-percentile sparse point from the mean camera centre
    #[arg(long, default_value_t = 10.0)]
    pub sky_radius_factor: f64,
    #[command(flatten)]
    #[serde(flatten)]
    pub layout: SkyLayout,
}

impl Default for SkyOptions {
    fn default() -> SkyOptions {
        crate::config::defaults()
    }
}

impl SkyOptions {
    /// Whether `views` get sky Gaussians, and why (for the log).
    pub fn wanted(&self, views: &[TrainView]) -> (bool, String) {
        let share = sky_share(views);
        let seen = match share {
            Some(f) => format!("the depth priors call {:.1} % of the pixels sky", 100.0 * f),
            None => "no depth priors".to_string(),
        };
        match self.mode {
            SkyMode::On => (true, format!("sky=on ({seen})")),
            SkyMode::Off => (false, format!("sky=off ({seen})")),
            SkyMode::Auto => (
                share.is_some_and(|f| f > AUTO_SKY_SHARE),
                format!("sky=auto: {seen}"),
            ),
        }
    }
}

/// `n` unit vectors evenly spread over the sphere (Fibonacci lattice).
pub fn fibonacci_sphere(n: usize) -> Vec<DVec3> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let t = golden * i as f64;
            DVec3::new(r * t.cos(), r * t.sin(), z)
        })
        .collect()
}

/// Fraction of the prior-covered pixels the depth priors call sky (inverse
/// depth ≤ 0), or `None` when no view has a depth prior.
pub fn sky_share(views: &[TrainView]) -> Option<f64> {
    let (mut sky, mut all) = (0usize, 0usize);
    for v in views {
        if let Some(p) = &v.prior_inv_depth {
            sky += p.data.iter().filter(|&&d| !prior_is_valid(d)).count();
            all += p.data.len();
        }
    }
    (all > 0).then(|| sky as f64 / all as f64)
}

/// The sky Gaussians for `views` (see the module comment); `sh_degree` is
/// the model's, higher bands start at zero.
pub fn sky_gaussians(
    sphere: &SkySphere,
    views: &[TrainView],
    layout: &SkyLayout,
    sh_degree: u32,
) -> Gaussians {
    let mut out = Gaussians::empty(sh_degree);
    if views.is_empty() || layout.spacing_px <= 0.0 {
        return out;
    }
    let mut fx: Vec<f64> = views.iter().map(|v| v.camera.intrinsics.fx).collect();
    fx.sort_by(f64::total_cmp);
    let spacing = (layout.spacing_px / fx[fx.len() / 2]).min(0.5);
    // Lattice points per unit area: one per spacing² of solid angle.
    let n = ((4.0 * std::f64::consts::PI) / (spacing * spacing)).ceil() as usize;
    // (lattice index, direction, colour): the index keeps the lattice order
    // once filled directions join.
    let mut kept: Vec<(usize, DVec3, [f32; 3])> = Vec::new();
    let mut unseen: Vec<(usize, DVec3)> = Vec::new();
    for (index, d) in fibonacci_sphere(n).into_iter().enumerate() {
        let p = sphere.centre + d * sphere.radius;
        // Sums over sky pixels and over views without priors.
        let (mut sky, mut sky_n) = ([0f64; 3], 0usize);
        let (mut any, mut any_n) = ([0f64; 3], 0usize);
        let mut in_view = false;
        for v in views {
            let Some(([u, vv], _)) = v.camera.project(p) else {
                continue;
            };
            let k = &v.camera.intrinsics;
            if u < 0.0 || vv < 0.0 || u >= k.width as f64 || vv >= k.height as f64 {
                continue;
            }
            let (x, y) = (u as usize, vv as usize);
            if x >= v.image.width || y >= v.image.height {
                continue;
            }
            in_view = true;
            let c = v.image.pixel(x, y);
            match &v.prior_inv_depth {
                Some(prior) => {
                    if !prior_is_valid(prior.pixel(x, y)[0]) {
                        (0..3).for_each(|i| sky[i] += c[i] as f64);
                        sky_n += 1;
                    }
                }
                None => {
                    (0..3).for_each(|i| any[i] += c[i] as f64);
                    any_n += 1;
                }
            }
        }
        let colour = if sky_n > 0 {
            sky.map(|s| (s / sky_n as f64) as f32)
        } else if any_n > 0 {
            any.map(|s| (s / any_n as f64) as f32)
        } else {
            if !in_view {
                unseen.push((index, d));
            }
            continue;
        };
        kept.push((index, d, colour));
    }
    fill_unseen(&mut kept, &unseen, layout.fill_deg);
    // Thin evenly to the cap (every k-th of the lattice order, which is
    // spread over the sphere), keeping the layout deterministic.
    let step = kept.len().div_ceil(layout.max_gaussians.max(1)).max(1);
    let spacing = spacing * (step as f64).sqrt();
    let sigma = (0.6 * spacing * sphere.radius) as f32;
    let tangent = sigma.ln();
    let radial = (0.01 * sigma).ln();
    let k = sh_coeffs(sh_degree);
    let mut sh = vec![0f32; 3 * k];
    let o = logit(layout.opacity.clamp(1e-3, 0.999));
    for (_, d, colour) in kept.into_iter().step_by(step) {
        let p = sphere.centre + d * sphere.radius;
        // The disc's third axis (its smallest scale) points radially.
        let q = Quat::from_rotation_arc(Vec3::Z, d.as_vec3().normalize());
        for c in 0..3 {
            sh[c] = (colour[c] - 0.5) / SH_C0;
        }
        out.push(
            p.as_vec3().to_array(),
            [tangent, tangent, radial],
            [q.w, q.x, q.y, q.z],
            o,
            &sh,
        );
    }
    out
}

/// Adds the `unseen` directions within `fill_deg` of a `kept` one, with
/// the nearest one's colour; `kept` stays in lattice order.
fn fill_unseen(kept: &mut Vec<(usize, DVec3, [f32; 3])>, unseen: &[(usize, DVec3)], fill_deg: f64) {
    if fill_deg <= 0.0 || kept.is_empty() || unseen.is_empty() {
        return;
    }
    let points: Vec<[f64; 3]> = kept.iter().map(|(_, d, _)| d.to_array()).collect();
    let tree: ImmutableKdTree<f64, 3> =
        ImmutableKdTree::new_from_slice(&points).expect("a non-empty point set builds a k-d tree");
    // Unit vectors: the chord of angle θ is 2·sin(θ/2).
    let chord = 2.0 * (0.5 * fill_deg.min(180.0).to_radians()).sin();
    let filled: Vec<(usize, DVec3, [f32; 3])> = unseen
        .iter()
        .filter_map(|&(index, d)| {
            let hit = tree
                .query(&d.to_array())
                .nearest_one::<SquaredEuclidean<f64>>()
                .execute();
            (hit.distance <= chord * chord).then(|| (index, d, kept[hit.item as usize].2))
        })
        .collect();
    kept.extend(filled);
    kept.sort_by_key(|(index, _, _)| *index);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Intrinsics, Pose};
    use crate::image::ImageF32;
    use crate::raster::{CpuRasterizer, Rasterizer, RenderOptions};
    use glam::DMat3;

    fn camera(centre: DVec3, w: u32, h: u32) -> Camera {
        // Looking along +y, image x = +x, image y = −z (up is up).
        let r = DMat3::from_cols(DVec3::X, -DVec3::Z, DVec3::Y).transpose();
        Camera {
            intrinsics: Intrinsics {
                width: w,
                height: h,
                fx: 30.0,
                fy: 30.0,
                cx: w as f64 / 2.0,
                cy: h as f64 / 2.0,
            },
            pose: Pose::from_rotation_translation(r, -(r * centre)),
        }
    }

    /// A view of a sky that is blue above the horizon row `h/2` and whose
    /// lower half the prior calls scene (inverse depth 0.1).
    fn view(centre: DVec3, with_prior: bool) -> TrainView {
        let (w, h) = (48, 32);
        let mut image = ImageF32::zeros(w, h, 3);
        let mut prior = ImageF32::zeros(w, h, 1);
        for y in 0..h {
            for x in 0..w {
                let px = image.pixel_mut(x, y);
                if y < h / 2 {
                    px.copy_from_slice(&[0.3, 0.5, 0.9]);
                } else {
                    px.copy_from_slice(&[0.4, 0.3, 0.2]);
                    prior.pixel_mut(x, y)[0] = 0.1;
                }
            }
        }
        TrainView {
            name: "v".into(),
            camera: camera(centre, w as u32, h as u32),
            image,
            mask: None,
            prior_normal: None,
            prior_inv_depth: with_prior.then_some(prior),
        }
    }

    #[test]
    fn unseen_directions_are_filled_from_the_nearest_sky_within_the_angle() {
        let views = vec![view(DVec3::ZERO, true)];
        let sphere = SkySphere {
            centre: DVec3::ZERO,
            radius: 100.0,
        };
        let seen = sky_gaussians(&sphere, &views, &SkyLayout::default(), 0);
        let layout = SkyLayout {
            fill_deg: 30.0,
            ..SkyLayout::default()
        };
        let filled = sky_gaussians(&sphere, &views, &layout, 0);
        assert!(
            filled.len() > seen.len() + seen.len() / 4,
            "{} filled vs {} seen",
            filled.len(),
            seen.len()
        );
        let dirs = |g: &Gaussians| -> Vec<DVec3> {
            (0..g.len())
                .map(|i| DVec3::from_array(g.mean(i).map(f64::from)).normalize())
                .collect()
        };
        let seen_dirs = dirs(&seen);
        let (w, h) = (48.0, 32.0);
        for (i, d) in dirs(&filled).into_iter().enumerate() {
            // Within the angle of a seen direction, and sky-blue.
            let nearest = seen_dirs
                .iter()
                .map(|s| s.angle_between(d).to_degrees())
                .fold(f64::INFINITY, f64::min);
            assert!(
                nearest <= 30.0 + 1e-9,
                "{d} is {nearest}° from the seen sky"
            );
            assert!((filled.sh[3 * i + 2] * SH_C0 + 0.5 - 0.9).abs() < 1e-5);
            // Never a direction the view sees as scene.
            if let Some(([u, v], _)) = views[0].camera.project(d * 100.0)
                && (0.0..w).contains(&u)
                && (0.0..h).contains(&v)
            {
                assert!(v < h / 2.0, "{d} is scene in the view (row {v})");
            }
        }
        // Filling nothing is the default.
        assert_eq!(SkyLayout::default().fill_deg, 0.0);
    }

    #[test]
    fn lattice_is_unit_and_balanced() {
        let d = fibonacci_sphere(1000);
        assert!(d.iter().all(|v| (v.length() - 1.0).abs() < 1e-12));
        let mean = d.iter().fold(DVec3::ZERO, |a, &v| a + v) / 1000.0;
        assert!(mean.length() < 1e-2, "{mean}");
        let up = d.iter().filter(|v| v.z > 0.0).count();
        assert_eq!(up, 500);
    }

    #[test]
    fn sphere_encloses_cameras_and_robust_points() {
        let cams = [
            camera(DVec3::new(-1.0, 0.0, 0.0), 8, 8),
            camera(DVec3::new(1.0, 0.0, 0.0), 8, 8),
        ];
        let mut pts = vec![[0.0, 2.0, 0.0]; 99];
        pts.push([0.0, 1e6, 0.0]); // one wild SfM outlier
        let s = SkySphere::around(&cams, &pts, 10.0);
        assert!(s.centre.length() < 1e-9);
        assert!((s.radius - 20.0).abs() < 1e-9, "{}", s.radius);
        assert_eq!(s.background().radius, 10.0);
    }

    #[test]
    fn sky_pixels_are_covered_and_the_scene_is_not() {
        let views = vec![
            view(DVec3::ZERO, true),
            view(DVec3::new(0.5, 0.0, 0.0), true),
        ];
        assert_eq!(sky_share(&views), Some(0.5));
        let sphere = SkySphere {
            centre: DVec3::ZERO,
            radius: 100.0,
        };
        let g = sky_gaussians(&sphere, &views, &SkyLayout::default(), 1);
        assert!(g.validate().is_ok());
        assert!(g.len() > 20, "{} sky Gaussians", g.len());
        // Only directions the prior calls sky in some view: above the horizon.
        assert!(g.means.chunks(3).all(|m| m[2] > 0.0));
        // Blue, flat and radial.
        assert!((g.sh[2] * SH_C0 + 0.5 - 0.9).abs() < 1e-5);
        let s = g.scale(0);
        assert!(s[2] < 0.02 * s[0]);
        // Rendered from the first view, the sky half has the sky's colour
        // (un-premultiplied) and most of its coverage: overlapping discs of
        // opacity 0.5 reach ≈ 0.75 before training raises their opacity.
        let (out, _) = CpuRasterizer
            .forward(&g, &views[0].camera, &RenderOptions::default())
            .unwrap();
        let (w, h) = (48, 32);
        let px = out.rgb.pixel(w / 2, h / 4);
        let a = out.alpha.pixel(w / 2, h / 4)[0];
        assert!(a > 0.6, "coverage {a}");
        assert!(
            (px[2] / a - 0.9).abs() < 0.1 && (px[0] / a - 0.3).abs() < 0.1,
            "{px:?} at coverage {a}"
        );
        // Without priors every direction the views see is kept.
        let all: Vec<_> = views
            .iter()
            .map(|v| view(v.camera.pose.center(), false))
            .collect();
        assert_eq!(sky_share(&all), None);
        let h2 = sky_gaussians(&sphere, &all, &SkyLayout::default(), 1);
        assert!(h2.len() > g.len() + g.len() / 2);
        // The cap thins the lattice.
        let capped = sky_gaussians(
            &sphere,
            &all,
            &SkyLayout {
                max_gaussians: 10,
                ..SkyLayout::default()
            },
            1,
        );
        assert!(capped.len() <= 10 && !capped.is_empty());
    }
}
