//! The inverse-depth loss with geometry-aware confidence (paper eqs. 8–11):
//! `w_d · |1/D̂ − 1/D_ext|`, where
//! `w_d = exp((cosφ − 1)/γ) · exp(−ε_d/τ)`, `cosφ` is the cosine between the
//! image gradients of `D̂` and `D_ext`, and `ε_d = L_id / median(1/D̂)`.
//!
//! `w_d` is a weight, not a path for gradients (stop-gradient): the gradient
//! is `w_d · sign(1/D̂ − 1/D_ext) · (−1/D̂²)`.
//!
//! The paper is inconsistent about the constants: its equation uses 0.01 in
//! the direction term and 0.1 in the magnitude term (and names them
//! `γ_d = 0.01`, `τ = 0.1`), while its ablation table labels the baseline
//! `γ_d = 0.1, τ = 0.01`. Both are parameters here; the defaults follow the
//! equation.
//!
//! Image gradients are central differences over the 4-neighbourhood. Where a
//! neighbour is missing (border, sky, masked) or either gradient vanishes,
//! the direction cue has no evidence and `cosφ` is taken as 1, so only the
//! magnitude cue weighs that pixel.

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
    /// Geometry-aware confidence w_d on/off (off: w_d = 1, the "w/o confidence" ablation)
    #[arg(
        long = "confidence",
        id = "confidence",
        default_value_t = true,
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
/// pixels where `supervise` holds, the depth is positive and the prior valid.
pub fn inverse_depth_loss(
    depth: &[f32],
    prior_inv: &[f32],
    supervise: &[bool],
    width: usize,
    height: usize,
    confidence: &Confidence,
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
        let norms = (g_hat[0] * g_hat[0] + g_hat[1] * g_hat[1]).sqrt()
            * (g_ext[0] * g_ext[0] + g_ext[1] * g_ext[1]).sqrt();
        if !(norms.is_finite() && norms > 0.0) {
            return 1.0;
        }
        ((g_hat[0] * g_ext[0] + g_hat[1] * g_ext[1]) / norms).clamp(-1.0, 1.0)
    };
    let inv_count = 1.0 / pixels as f32;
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
    let value = per_pixel.iter().map(|e| e.0 as f64).sum::<f64>() / pixels as f64;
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
        let out = inverse_depth_loss(
            &depth,
            &prior,
            &vec![true; w * h],
            w,
            h,
            &Confidence::default(),
        );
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
        let conf = Confidence::default();
        let out = inverse_depth_loss(&depth, &prior, &vec![true; w * h], w, h, &conf);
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
            w,
            h,
            &Confidence {
                enabled: false,
                ..conf
            },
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
            ..Confidence::default()
        };
        let out = inverse_depth_loss(&depth, &prior, &supervise, w, h, &conf);
        assert_eq!(out.loss.pixels, w * h - 1);
        for i in 0..w * h {
            let eps = 1e-3;
            let mut p = depth.clone();
            p[i] += eps;
            let mut m = depth.clone();
            m[i] -= eps;
            let fd = (inverse_depth_loss(&p, &prior, &supervise, w, h, &conf)
                .loss
                .value
                - inverse_depth_loss(&m, &prior, &supervise, w, h, &conf)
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
        let weighted = inverse_depth_loss(&depth, &prior, &supervise, w, h, &Confidence::default());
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
        let out = inverse_depth_loss(
            &depth,
            &prior,
            &vec![true; w * h],
            w,
            h,
            &Confidence::default(),
        );
        assert_eq!(out.loss.pixels, w * h - 3);
        assert_eq!(&out.loss.grad[0..3], &[0.0; 3]);
        let none = inverse_depth_loss(
            &depth,
            &prior,
            &vec![false; w * h],
            w,
            h,
            &Confidence::default(),
        );
        assert_eq!((none.loss.value, none.loss.pixels), (0.0, 0));
    }
}
