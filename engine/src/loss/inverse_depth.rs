//! The inverse-depth loss with geometry-aware confidence (paper eqs. 8–11):
//! `w_d · |1/D̂ − 1/D_ext|`, where
//! `w_d = exp((cosφ − 1)/γ) · exp(−ε_d/τ)`, `cosφ` is the cosine between the
//! image gradients of `D̂` and `D_ext`, and `ε_d = L_id / median(1/D̂)`.
//!
//! `w_d` is a weight, not a path for gradients (stop-gradient): the gradient
//! is `w_d · sign(1/D̂ − 1/D_ext) · (−1/D̂²)`.
//!
//! `w_d` is off by default (`w_d = 1`), which departs from the paper: on the
//! synthetic city, whose aligned priors are right where the model is wrong,
//! its magnitude cue `exp(−ε_d/τ)` weighs the largest errors least, and the
//! default run scored test PSNR 26.07 dB and F1 0.808 without it against
//! 25.75 dB and 0.722 with it (docs/benchmarks.md, "Depth consistency that
//! acts"). With real monocular priors, which are wrong in places, it may
//! pay; `confidence: true` switches it on.
//!
//! The paper is inconsistent about the constants: its equation uses 0.01 in
//! the direction term and 0.1 in the magnitude term (and names them
//! `γ_d = 0.01`, `τ = 0.1`), while its ablation table labels the baseline
//! `γ_d = 0.1, τ = 0.01`. Both are parameters here; the defaults follow the
//! equation.
//!
//! Units ([`InvDepthUnits`]): the paper's `L_id` is in reciprocal scene
//! units, so its pull on the geometry shrinks with the square of the scene's
//! scale (gradient `∝ 1/D̂²`): in a city measured in metres, seen from 90 m,
//! a roof 8 m too high costs `|1/82 − 1/90| ≈ 0.001` against an L1 of
//! `≈ 0.03`. `relative` (ours, the default) divides the term by the median
//! of the view's valid prior inverse depths inside the caller's mask, a
//! per-view constant, so the loss is a relative inverse-depth error and the
//! same `λ3` means the same thing at any scale; `absolute` is the equation
//! as printed. `ε_d` is the paper's in both.
//!
//! Image gradients are central differences over the 4-neighbourhood. Where a
//! neighbour is missing (border, sky, masked) or either gradient is flatter
//! than `min_slope` (relative depth change per pixel), the direction cue has
//! no evidence and `cosφ` is taken as 1, so only the magnitude cue weighs
//! that pixel. The floor is ours: on a surface facing the camera the depth
//! gradient is the prior's noise, whose direction is random, and with
//! `γ_d = 0.01` a random direction gives `w_d ≈ 0`. On the synthetic
//! city's priors (noise ≈ 0.8 % per pixel) the paper's rule (`min_slope =
//! 0`) leaves a median `w_d` of 0 even where the rendered depth is right,
//! which switches `L_id` off.

use rayon::prelude::*;

use super::normal::MapLoss;

/// Constants of the geometry-aware confidence `w_d`. The paper's equation
/// uses 0.01 in the direction term and 0.1 in the magnitude term, while its
/// ablation table labels the baseline γ_d = 0.1, τ = 0.01; the defaults
/// follow the equation.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize, clap::Args)]
pub struct Confidence {
    /// γ_d of w_d's direction term (paper's equation: 0.01; its ablation table says 0.1)
    #[arg(
        long = "confidence-gamma",
        id = "confidence_gamma",
        default_value_t = 0.01
    )]
    #[serde(rename = "confidence_gamma")]
    pub gamma: f32,
    /// τ of w_d's magnitude term (paper's equation: 0.1; its ablation table says 0.01)
    #[arg(long = "confidence-tau", id = "confidence_tau", default_value_t = 0.1)]
    #[serde(rename = "confidence_tau")]
    pub tau: f32,
    /// w_d's direction cue needs both depth gradients above this slope (per pixel, relative to the depth); flatter, their direction is noise and cos φ is taken as 1 (ours; 0: the paper's rule)
    #[arg(
        long = "confidence-min-slope",
        id = "confidence_min_slope",
        default_value_t = 0.02
    )]
    #[serde(rename = "confidence_min_slope")]
    pub min_slope: f32,
    /// Geometry-aware confidence w_d on/off (off, the default: w_d = 1; on: the paper's weighting, which on the synthetic city suppresses L_id where the depth is most wrong)
    #[arg(
        long = "confidence",
        id = "confidence",
        default_value_t = false,
        action = clap::ArgAction::Set
    )]
    #[serde(rename = "confidence")]
    pub enabled: bool,
}

impl Default for Confidence {
    fn default() -> Confidence {
        crate::config::defaults()
    }
}

/// What `L_id` is measured in (see the module documentation).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InvDepthUnits {
    /// `|1/D̂ − 1/D_ext|` in reciprocal scene units (the paper's equation).
    Absolute,
    /// The same divided by the median valid prior inverse depth of the
    /// view's masked pixels: scale-free (ours).
    #[default]
    Relative,
}

crate::named_enum!(InvDepthUnits, "inverse-depth units", {
    Absolute => "absolute",
    Relative => "relative",
});

impl InvDepthUnits {
    /// Factor on `L_id` and its gradient for a view with inverse-depth
    /// prior `prior_inv` and geometry mask `mask` (`None`: every pixel):
    /// 1 for `absolute`; for `relative`, one over the median valid prior
    /// inverse depth (1 when the view has no valid prior pixel).
    pub fn scale(self, prior_inv: &[f32], mask: Option<&[bool]>) -> f32 {
        match self {
            InvDepthUnits::Absolute => 1.0,
            InvDepthUnits::Relative => {
                let valid: Vec<f32> = prior_inv
                    .iter()
                    .enumerate()
                    .filter(|&(p, &v)| prior_is_valid(v) && mask.is_none_or(|m| m[p]))
                    .map(|(_, &v)| v)
                    .collect();
                if valid.is_empty() {
                    1.0
                } else {
                    1.0 / median(valid)
                }
            }
        }
    }
}

/// The inverse-depth term and the confidence map it used.
#[derive(Clone, Debug, PartialEq)]
pub struct InverseDepthLoss {
    /// Mean of `w_d · L_id` over the supervised pixels; gradient w.r.t. `D̂`.
    pub loss: MapLoss,
    /// `w_d` per pixel (0 where the pixel was not supervised).
    pub confidence: Vec<f32>,
}

/// A usable prior inverse depth: finite and positive. Zero or negative marks
/// the sky (infinitely far) or a pixel without a prior.
#[inline]
pub fn prior_is_valid(inv: f32) -> bool {
    inv.is_finite() && inv > 0.0
}

/// `λ`-free inverse-depth loss of the rendered z-depth `depth` against the
/// aligned prior inverse depth `prior_inv` on a `width × height` image, over
/// pixels where `supervise` holds, the depth is positive and the prior valid;
/// loss and gradient are multiplied by `scale` ([`InvDepthUnits::scale`]).
pub fn inverse_depth_loss(
    depth: &[f32],
    prior_inv: &[f32],
    supervise: &[bool],
    (width, height): (usize, usize),
    confidence: &Confidence,
    scale: f32,
) -> InverseDepthLoss {
    let n = width * height;
    assert_eq!(depth.len(), n, "depth map size");
    assert_eq!(prior_inv.len(), n, "prior map size");
    assert_eq!(supervise.len(), n, "supervision mask size");
    let used: Vec<bool> = (0..n)
        .map(|p| {
            supervise[p] && depth[p].is_finite() && depth[p] > 0.0 && prior_is_valid(prior_inv[p])
        })
        .collect();
    let pixels = used.iter().filter(|&&u| u).count();
    if pixels == 0 {
        return InverseDepthLoss {
            loss: MapLoss {
                value: 0.0,
                grad: vec![0.0; n],
                pixels,
            },
            confidence: vec![0.0; n],
        };
    }
    let median_inv = median(
        (0..n)
            .filter(|&p| used[p])
            .map(|p| 1.0 / depth[p])
            .collect(),
    );
    let prior_depth = |p: usize| 1.0 / prior_inv[p];
    let cos_phi = |x: usize, y: usize| -> f32 {
        if x == 0 || y == 0 || x + 1 >= width || y + 1 >= height {
            return 1.0;
        }
        let (l, r, u, d) = (
            y * width + x - 1,
            y * width + x + 1,
            (y - 1) * width + x,
            (y + 1) * width + x,
        );
        if !(used[l] && used[r] && used[u] && used[d]) {
            return 1.0;
        }
        let g_hat = [depth[r] - depth[l], depth[d] - depth[u]];
        let g_ext = [
            prior_depth(r) - prior_depth(l),
            prior_depth(d) - prior_depth(u),
        ];
        let (n_hat, n_ext) = (
            (g_hat[0] * g_hat[0] + g_hat[1] * g_hat[1]).sqrt(),
            (g_ext[0] * g_ext[0] + g_ext[1] * g_ext[1]).sqrt(),
        );
        // A central difference spans two pixels.
        let floor = 2.0 * confidence.min_slope;
        if !(n_hat > floor * depth[y * width + x] && n_ext > floor * prior_depth(y * width + x)) {
            return 1.0;
        }
        let norms = n_hat * n_ext;
        if !(norms.is_finite() && norms > 0.0) {
            return 1.0;
        }
        ((g_hat[0] * g_ext[0] + g_hat[1] * g_ext[1]) / norms).clamp(-1.0, 1.0)
    };
    let inv_count = scale / pixels as f32;
    let per_pixel: Vec<(f32, f32, f32)> = (0..n)
        .into_par_iter()
        .map(|p| {
            if !used[p] {
                return (0.0, 0.0, 0.0);
            }
            let inv = 1.0 / depth[p];
            let diff = inv - prior_inv[p];
            let l = diff.abs();
            let w = if confidence.enabled {
                let eps = l / median_inv;
                ((cos_phi(p % width, p / width) - 1.0) / confidence.gamma).exp()
                    * (-eps / confidence.tau).exp()
            } else {
                1.0
            };
            let sign = if diff > 0.0 {
                1.0
            } else if diff < 0.0 {
                -1.0
            } else {
                0.0
            };
            (w * l, w, inv_count * w * sign * (-inv * inv))
        })
        .collect();
    let value = scale as f64 * per_pixel.iter().map(|e| e.0 as f64).sum::<f64>() / pixels as f64;
    InverseDepthLoss {
        loss: MapLoss {
            value,
            grad: per_pixel.iter().map(|e| e.2).collect(),
            pixels,
        },
        confidence: per_pixel.iter().map(|e| e.1).collect(),
    }
}

/// Median (lower median for even counts) of a non-empty set of finite values.
fn median(mut v: Vec<f32>) -> f32 {
    let mid = (v.len() - 1) / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f32::total_cmp);
    *m
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The paper's weighting, switched on (the default is off).
    fn on() -> Confidence {
        Confidence {
            enabled: true,
            ..Confidence::default()
        }
    }

    fn scene(w: usize, h: usize) -> (Vec<f32>, Vec<f32>) {
        let depth: Vec<f32> = (0..w * h)
            .map(|p| 2.0 + 0.1 * (p % w) as f32 + 0.05 * (p / w) as f32 + 0.02 * (p as f32).sin())
            .collect();
        let prior: Vec<f32> = depth
            .iter()
            .enumerate()
            .map(|(p, d)| 1.0 / (d * (1.0 + 0.03 * (p as f32 * 0.7).cos())))
            .collect();
        (depth, prior)
    }

    #[test]
    fn perfect_prior_costs_nothing_and_has_full_confidence() {
        let (w, h) = (8, 6);
        let (depth, _) = scene(w, h);
        let prior: Vec<f32> = depth.iter().map(|d| 1.0 / d).collect();
        let out = inverse_depth_loss(&depth, &prior, &vec![true; w * h], (w, h), &on(), 1.0);
        assert!(out.loss.value < 1e-6);
        assert!(
            out.confidence.iter().all(|&c| (c - 1.0).abs() < 1e-3),
            "{:?}",
            out.confidence
        );
    }

    #[test]
    fn confidence_follows_the_formula() {
        let (w, h) = (8, 6);
        let (depth, prior) = scene(w, h);
        let conf = on();
        let out = inverse_depth_loss(&depth, &prior, &vec![true; w * h], (w, h), &conf, 1.0);
        let mut inv: Vec<f32> = depth.iter().map(|d| 1.0 / d).collect();
        inv.sort_by(f32::total_cmp);
        let median = inv[(inv.len() - 1) / 2];
        // An interior pixel: recompute w_d by hand.
        let (x, y) = (3, 2);
        let p = y * w + x;
        let gd = [depth[p + 1] - depth[p - 1], depth[p + w] - depth[p - w]];
        let pd = |q: usize| 1.0 / prior[q];
        let ge = [pd(p + 1) - pd(p - 1), pd(p + w) - pd(p - w)];
        let cos = (gd[0] * ge[0] + gd[1] * ge[1])
            / ((gd[0] * gd[0] + gd[1] * gd[1]).sqrt() * (ge[0] * ge[0] + ge[1] * ge[1]).sqrt());
        let l = (1.0 / depth[p] - prior[p]).abs();
        let want = ((cos - 1.0) / 0.01).exp() * (-(l / median) / 0.1).exp();
        assert!(
            (out.confidence[p] - want).abs() < 1e-5,
            "{} vs {want}",
            out.confidence[p]
        );
        // Without confidence every supervised pixel weighs 1.
        let plain = inverse_depth_loss(
            &depth,
            &prior,
            &vec![true; w * h],
            (w, h),
            &Confidence {
                enabled: false,
                ..conf
            },
            1.0,
        );
        assert!(plain.confidence.iter().all(|&c| c == 1.0));
        assert!(plain.loss.value >= out.loss.value);
    }

    #[test]
    fn gradient_matches_finite_differences_with_weights_held() {
        let (w, h) = (7, 5);
        let (depth, prior) = scene(w, h);
        let mut supervise = vec![true; w * h];
        supervise[8] = false;
        let conf = Confidence {
            enabled: false,
            ..on()
        };
        let out = inverse_depth_loss(&depth, &prior, &supervise, (w, h), &conf, 1.0);
        assert_eq!(out.loss.pixels, w * h - 1);
        for i in 0..w * h {
            let eps = 1e-3;
            let mut p = depth.clone();
            p[i] += eps;
            let mut m = depth.clone();
            m[i] -= eps;
            let fd = (inverse_depth_loss(&p, &prior, &supervise, (w, h), &conf, 1.0)
                .loss
                .value
                - inverse_depth_loss(&m, &prior, &supervise, (w, h), &conf, 1.0)
                    .loss
                    .value)
                / (2.0 * eps as f64);
            assert!(
                (fd - out.loss.grad[i] as f64).abs() < 1e-5,
                "{i}: {fd} vs {}",
                out.loss.grad[i]
            );
        }
        // With confidence the gradient is w_d times the plain one (stop-gradient).
        let weighted = inverse_depth_loss(&depth, &prior, &supervise, (w, h), &on(), 1.0);
        for i in 0..w * h {
            let want = weighted.confidence[i] * out.loss.grad[i];
            assert!((weighted.loss.grad[i] - want).abs() < 1e-7);
        }
    }

    #[test]
    fn sky_and_invalid_priors_are_excluded() {
        let (w, h) = (4, 3);
        let (depth, mut prior) = scene(w, h);
        prior[0] = 0.0;
        prior[1] = f32::NAN;
        prior[2] = -1.0;
        let out = inverse_depth_loss(&depth, &prior, &vec![true; w * h], (w, h), &on(), 1.0);
        assert_eq!(out.loss.pixels, w * h - 3);
        assert_eq!(&out.loss.grad[0..3], &[0.0; 3]);
        let none = inverse_depth_loss(&depth, &prior, &vec![false; w * h], (w, h), &on(), 1.0);
        assert_eq!((none.loss.value, none.loss.pixels), (0.0, 0));
    }

    /// `relative` makes the term scale-free: the same scene in units k
    /// times smaller scores the same, where `absolute` scores k times more.
    #[test]
    fn relative_units_do_not_depend_on_the_scene_scale() {
        let (w, h) = (8, 6);
        let (depth, prior) = scene(w, h);
        let all = vec![true; w * h];
        let conf = on();
        let k = 40.0f32;
        let small_depth: Vec<f32> = depth.iter().map(|d| d / k).collect();
        let small_prior: Vec<f32> = prior.iter().map(|v| v * k).collect();
        let score = |d: &[f32], pr: &[f32], units: InvDepthUnits| {
            inverse_depth_loss(d, pr, &all, (w, h), &conf, units.scale(pr, None))
                .loss
                .value
        };
        let (a, b) = (
            score(&depth, &prior, InvDepthUnits::Relative),
            score(&small_depth, &small_prior, InvDepthUnits::Relative),
        );
        assert!(a > 0.0 && ((a - b) / a).abs() < 1e-5, "{a} vs {b}");
        let (a, b) = (
            score(&depth, &prior, InvDepthUnits::Absolute),
            score(&small_depth, &small_prior, InvDepthUnits::Absolute),
        );
        assert!(((b / a) - k as f64).abs() < 1e-3 * k as f64, "{a} vs {b}");
        // The median covers the valid prior pixels inside the mask only.
        let mut masked = prior.clone();
        masked[0] = 0.0;
        let mask: Vec<bool> = (0..w * h).map(|p| p % 2 == 0).collect();
        let mut kept: Vec<f32> = (0..w * h)
            .filter(|&p| mask[p] && p != 0)
            .map(|p| prior[p])
            .collect();
        kept.sort_by(f32::total_cmp);
        let want = 1.0 / kept[(kept.len() - 1) / 2];
        assert_eq!(InvDepthUnits::Relative.scale(&masked, Some(&mask)), want);
        assert_eq!(InvDepthUnits::Relative.scale(&[0.0, -1.0], None), 1.0);
    }

    /// A surface facing the camera: the rendered depth is flat and the
    /// prior flat up to noise. Below the slope floor the direction cue has
    /// no evidence (w_d is the magnitude cue alone); with the paper's rule
    /// (floor 0) the noise's random directions drive w_d towards 0.
    #[test]
    fn flat_surfaces_keep_the_magnitude_cue_only() {
        let (w, h) = (16, 12);
        let depth = vec![50.0f32; w * h];
        let prior: Vec<f32> = (0..w * h)
            .map(|p| 1.0 / (51.0 + 0.3 * ((p * 7919) % 13) as f32 / 13.0))
            .collect();
        let all = vec![true; w * h];
        let with_floor = on();
        let paper = Confidence {
            min_slope: 0.0,
            ..with_floor
        };
        let a = inverse_depth_loss(&depth, &prior, &all, (w, h), &with_floor, 1.0);
        let b = inverse_depth_loss(&depth, &prior, &all, (w, h), &paper, 1.0);
        let median_inv = 1.0 / 50.0f32;
        for (p, (&c, &v)) in a.confidence.iter().zip(&prior).enumerate() {
            let eps = (1.0 / 50.0 - v).abs() / median_inv;
            let want = (-eps / with_floor.tau).exp();
            assert!((c - want).abs() < 1e-5, "{p}");
        }
        // The rendered gradient vanishes, so the paper's rule also takes
        // cos φ = 1 here; give the render a slight noisy tilt instead.
        let tilted: Vec<f32> = (0..w * h)
            .map(|p| 50.0 + 0.01 * ((p * 104_729) % 17) as f32)
            .collect();
        let a = inverse_depth_loss(&tilted, &prior, &all, (w, h), &with_floor, 1.0);
        let b2 = inverse_depth_loss(&tilted, &prior, &all, (w, h), &paper, 1.0);
        let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
        assert!(mean(&a.confidence) > 0.5, "{}", mean(&a.confidence));
        assert!(
            mean(&b2.confidence) < 0.5 * mean(&a.confidence),
            "{} vs {}",
            mean(&b2.confidence),
            mean(&a.confidence)
        );
        assert!(b.loss.value > 0.0);
    }
}
