//! Per-view scale/shift alignment of a monocular depth prior to the sparse
//! SfM depths, and rejection of views whose alignment is implausible.
//!
//! The data of one view are pairs `(x_k, y_k)`: the prior sampled at the
//! keypoint of an SfM point (in the fit space of its
//! [`DepthKind`](super::convention::DepthKind), inverse depth for
//! Depth-Anything-V2) and that point's own value (`1/z` of its camera-space
//! depth). The model is `y ≈ scale · x + shift`.
//!
//! Two estimators:
//!
//! * [`AlignMethod::MedianMad`] — the rule of CityGaussian and
//!   Hierarchical-3DGS (`make_depth_scale.py`), kept to reproduce them:
//!   `t = median`, `s = mean |v − median|` of both sides,
//!   `scale = s_y / s_x`, `shift = t_y − t_x · scale`, with more than 10
//!   points and a range of `y` above `1e-3`. It matches location and spread,
//!   so a cluster of wrong SfM points or a prior that is not affine over the
//!   whole view shifts both estimates.
//! * [`AlignMethod::RobustLstsq`] (default) — the "robust fitting" the
//!   paper describes: Huber IRLS started from the median-mad estimate, the
//!   residual scale `σ` re-estimated from the MAD of residuals at every
//!   step, then a final least-squares fit on the points within `3σ`, which
//!   removes the small bias (≈ outlier fraction × 1.345σ) that Huber's
//!   bounded weights leave. The Huber objective is convex, so the result
//!   does not hinge on the start. A least-median-of-squares start is not
//!   used: on nadir views where more than half the points lie on
//!   flat ground (constant SfM inverse depth while the prior varies by its
//!   low-frequency warp), the best LMedS line is the flat one and the fit
//!   degenerates to a zero or negative scale.
//!
//! Everything is deterministic.

use serde::{Deserialize, Serialize};

/// How a view's scale and shift are estimated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AlignMethod {
    MedianMad,
    RobustLstsq,
}

crate::named_enum!(AlignMethod, "alignment method", {
    MedianMad => "median-mad",
    RobustLstsq => "robust-lstsq",
});

/// Consistency factor of the MAD for Gaussian noise: `σ ≈ 1.4826 · MAD`.
const MAD_TO_SIGMA: f64 = 1.4826;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, clap::Args)]
pub struct AlignParams {
    /// Scale/shift estimator: robust-lstsq, or median-mad (CityGaussian / Hierarchical-3DGS, to reproduce them)
    #[arg(long, value_enum, default_value_t = AlignMethod::RobustLstsq)]
    pub method: AlignMethod,
    /// A view needs more than this many SfM points to be aligned (Hierarchical-3DGS: 10)
    #[arg(long, default_value_t = 10)]
    pub min_points: usize,
    /// A view needs an SfM (inverse) depth range above this (Hierarchical-3DGS: 1e-3)
    #[arg(long, default_value_t = 1e-3)]
    pub min_range: f64,
    /// Huber threshold of robust-lstsq, in units of the robust residual scale σ
    #[arg(long, default_value_t = 1.345)]
    pub huber_k: f64,
    /// Points within this many σ of the fit count as inliers (and enter robust-lstsq's final least-squares step)
    #[arg(long, default_value_t = 3.0)]
    pub inlier_sigmas: f64,
    /// Iterations of robust-lstsq's reweighting at most
    #[arg(long, default_value_t = 50)]
    pub max_iters: usize,
}

impl Default for AlignParams {
    fn default() -> Self {
        crate::config::defaults()
    }
}

/// A successful fit of one view.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ViewFit {
    pub scale: f64,
    pub shift: f64,
    /// Correspondences the fit saw.
    pub points: usize,
    /// Points whose residual is within `inlier_sigmas · σ`.
    pub inliers: usize,
    /// RMS residual over the inliers, in fit-space units.
    pub residual_rms: f64,
    /// Robust residual scale σ (1.4826 · median |r|) over all points.
    pub residual_sigma: f64,
}

/// Why a view got no depth prior.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, thiserror::Error)]
#[serde(tag = "reason", rename_all = "kebab-case")]
pub enum DropReason {
    #[error("no prior map for this view")]
    NoPrior,
    #[error("{points} usable SfM points, more than {min_points} needed")]
    TooFewPoints { points: usize, min_points: usize },
    #[error("SfM depth range {range:.3e} is not above {min_range:.1e}")]
    NarrowRange { range: f64, min_range: f64 },
    #[error("the prior is constant at the SfM points")]
    FlatPrior,
    #[error("fitted scale {scale:.4e} is not positive (prior ordered against the SfM depths)")]
    NonPositiveScale { scale: f64 },
    #[error("scale {scale:.4e} is {ratio:.3}× the median scale {median:.4e}, outside [{lo}, {hi}]")]
    ScaleOutlier {
        scale: f64,
        median: f64,
        ratio: f64,
        lo: f64,
        hi: f64,
    },
}

/// Fits `y ≈ scale · x + shift` for one view.
pub fn fit_view(x: &[f64], y: &[f64], params: &AlignParams) -> Result<ViewFit, DropReason> {
    assert_eq!(x.len(), y.len(), "correspondence arrays differ in length");
    let n = x.len();
    if n <= params.min_points {
        return Err(DropReason::TooFewPoints {
            points: n,
            min_points: params.min_points,
        });
    }
    let (ymin, ymax) = y
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    let range = ymax - ymin;
    if range.partial_cmp(&params.min_range) != Some(std::cmp::Ordering::Greater) {
        return Err(DropReason::NarrowRange {
            range,
            min_range: params.min_range,
        });
    }
    let (scale, shift) = match params.method {
        AlignMethod::MedianMad => median_mad(x, y)?,
        AlignMethod::RobustLstsq => robust_lstsq(x, y, params)?,
    };
    if scale.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return Err(DropReason::NonPositiveScale { scale });
    }
    Ok(summarise(x, y, scale, shift, params.inlier_sigmas))
}

/// CityGaussian / Hierarchical-3DGS: match medians and mean absolute
/// deviations from the median.
pub fn median_mad(x: &[f64], y: &[f64]) -> Result<(f64, f64), DropReason> {
    let (tx, sx) = median_and_mean_abs_dev(x);
    let (ty, sy) = median_and_mean_abs_dev(y);
    if sx <= 0.0 || !sx.is_finite() {
        return Err(DropReason::FlatPrior);
    }
    let scale = sy / sx;
    Ok((scale, ty - tx * scale))
}

fn median_and_mean_abs_dev(v: &[f64]) -> (f64, f64) {
    let mut buf = v.to_vec();
    let t = median_in_place(&mut buf);
    let s = v.iter().map(|a| (a - t).abs()).sum::<f64>() / v.len() as f64;
    (t, s)
}

/// Median (mean of the two middle values for even lengths, as NumPy);
/// reorders `v`. `v` must be non-empty and free of NaN.
pub fn median_in_place(v: &mut [f64]) -> f64 {
    let n = v.len();
    assert!(n > 0, "median of an empty slice");
    let mid = n / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    let hi = *m;
    if n % 2 == 1 {
        hi
    } else {
        let lo = v[..mid].iter().copied().fold(f64::NEG_INFINITY, f64::max);
        0.5 * (lo + hi)
    }
}

fn median_abs_residual(x: &[f64], y: &[f64], s: f64, t: f64, buf: &mut Vec<f64>) -> f64 {
    buf.clear();
    buf.extend(x.iter().zip(y).map(|(&a, &b)| (b - s * a - t).abs()));
    median_in_place(buf)
}

/// Weighted least squares line; `None` when the weighted `x` has no spread.
fn weighted_line(x: &[f64], y: &[f64], w: &[f64]) -> Option<(f64, f64)> {
    let sw: f64 = w.iter().sum();
    if sw <= 0.0 {
        return None;
    }
    let mx = x.iter().zip(w).map(|(a, b)| a * b).sum::<f64>() / sw;
    let my = y.iter().zip(w).map(|(a, b)| a * b).sum::<f64>() / sw;
    let mut sxx = 0.0;
    let mut sxy = 0.0;
    for ((&a, &b), &wi) in x.iter().zip(y).zip(w) {
        sxx += wi * (a - mx) * (a - mx);
        sxy += wi * (a - mx) * (b - my);
    }
    if sxx <= f64::EPSILON * sw * (mx * mx).max(1e-300) || sxx <= 0.0 {
        return None;
    }
    let s = sxy / sxx;
    Some((s, my - s * mx))
}

fn robust_lstsq(x: &[f64], y: &[f64], p: &AlignParams) -> Result<(f64, f64), DropReason> {
    let n = x.len();
    let mut buf = Vec::with_capacity(n);

    // 1. Start from the median-mad estimate (least squares if the prior's
    //    spread is degenerate in the median sense), σ from its residuals.
    let (mut s, mut t) = match median_mad(x, y) {
        Ok(st) => st,
        Err(_) => weighted_line(x, y, &vec![1.0; n]).ok_or(DropReason::FlatPrior)?,
    };
    let floor = sigma_floor(y);
    let mut sigma = (MAD_TO_SIGMA * median_abs_residual(x, y, s, t, &mut buf)).max(floor);

    // 2. Huber IRLS.
    let mut w = vec![1.0; n];
    for _ in 0..p.max_iters {
        let k = p.huber_k * sigma;
        for ((wi, &a), &b) in w.iter_mut().zip(x).zip(y) {
            let r = (b - s * a - t).abs();
            *wi = if r <= k { 1.0 } else { k / r };
        }
        let Some((s2, t2)) = weighted_line(x, y, &w) else {
            break;
        };
        let converged = (s2 - s).abs() <= 1e-12 * s.abs().max(1e-30)
            && (t2 - t).abs() <= 1e-12 * t.abs().max(1e-30);
        s = s2;
        t = t2;
        sigma = (MAD_TO_SIGMA * median_abs_residual(x, y, s, t, &mut buf)).max(floor);
        if converged {
            break;
        }
    }

    // 3. Plain least squares on the inliers of the Huber fit.
    let cut = p.inlier_sigmas * sigma;
    for ((wi, &a), &b) in w.iter_mut().zip(x).zip(y) {
        *wi = if (b - s * a - t).abs() <= cut {
            1.0
        } else {
            0.0
        };
    }
    if let Some((s2, t2)) = weighted_line(x, y, &w) {
        s = s2;
        t = t2;
    }
    Ok((s, t))
}

/// Smallest residual scale, relative to the spread of `y`: on noise-free
/// data σ is pure rounding error and a cut at `3σ` would reject points that
/// sit on the line.
fn sigma_floor(y: &[f64]) -> f64 {
    let (lo, hi) = y
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    1e-9 * (hi - lo)
}

fn summarise(x: &[f64], y: &[f64], scale: f64, shift: f64, inlier_sigmas: f64) -> ViewFit {
    let mut buf = Vec::with_capacity(x.len());
    let sigma = MAD_TO_SIGMA * median_abs_residual(x, y, scale, shift, &mut buf);
    let cut = inlier_sigmas * sigma.max(sigma_floor(y));
    let (mut inliers, mut sq) = (0usize, 0.0f64);
    for (&a, &b) in x.iter().zip(y) {
        let r = b - scale * a - shift;
        if r.abs() <= cut {
            inliers += 1;
            sq += r * r;
        }
    }
    ViewFit {
        scale,
        shift,
        points: x.len(),
        inliers,
        residual_rms: if inliers > 0 {
            (sq / inliers as f64).sqrt()
        } else {
            0.0
        },
        residual_sigma: sigma,
    }
}

/// Views whose scale is far from the others' (a failed prior, a view of the
/// sky, an SfM registration error). Returns the median scale of the fitted
/// views and, per view, `Some(reason)` where that view is to be dropped.
/// Views that already failed (`None`) are not counted in the median.
pub fn scale_outliers(
    scales: &[Option<f64>],
    lo: f64,
    hi: f64,
) -> (Option<f64>, Vec<Option<DropReason>>) {
    let mut fitted: Vec<f64> = scales.iter().flatten().copied().collect();
    if fitted.is_empty() {
        return (None, vec![None; scales.len()]);
    }
    let median = median_in_place(&mut fitted);
    let verdicts = scales
        .iter()
        .map(|s| {
            let s = (*s)?;
            let ratio = s / median;
            (!(lo..=hi).contains(&ratio)).then_some(DropReason::ScaleOutlier {
                scale: s,
                median,
                ratio,
                lo,
                hi,
            })
        })
        .collect();
    (Some(median), verdicts)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// `n` correspondences of `y = s·x + t` with Gaussian-ish noise, a
    /// fraction of gross outliers, deterministic.
    fn synthetic(
        n: usize,
        s: f64,
        t: f64,
        noise: f64,
        outliers: f64,
        seed: u64,
    ) -> (Vec<f64>, Vec<f64>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut x = Vec::new();
        let mut y = Vec::new();
        for _ in 0..n {
            let xi: f64 = rng.random_range(0.05..1.0);
            // Sum of uniforms: cheap near-Gaussian noise with unit variance.
            let g: f64 = (0..12).map(|_| rng.random::<f64>()).sum::<f64>() - 6.0;
            let mut yi = s * xi + t + noise * g;
            if rng.random::<f64>() < outliers {
                // Wrong SfM points, one-sided as from a mismatched feature
                // track in the sky or through a window: far too close.
                yi = s * xi + t + rng.random_range(0.2..1.0) * s;
            }
            x.push(xi);
            y.push(yi);
        }
        (x, y)
    }

    #[test]
    fn both_methods_are_exact_on_clean_data() {
        let (x, y) = synthetic(200, 0.37, 0.05, 0.0, 0.0, 1);
        for method in [AlignMethod::MedianMad, AlignMethod::RobustLstsq] {
            let p = AlignParams {
                method,
                ..Default::default()
            };
            let f = fit_view(&x, &y, &p).unwrap();
            assert!((f.scale - 0.37).abs() < 1e-9, "{method}: {f:?}");
            assert!((f.shift - 0.05).abs() < 1e-9, "{method}: {f:?}");
            assert_eq!(f.inliers, 200);
        }
    }

    #[test]
    fn robust_lstsq_beats_median_mad_with_outliers() {
        let (s, t) = (0.37, 0.05);
        let mut err = [0.0f64; 2];
        for seed in 0..20 {
            let (x, y) = synthetic(400, s, t, 0.002, 0.25, seed);
            for (k, method) in [AlignMethod::MedianMad, AlignMethod::RobustLstsq]
                .into_iter()
                .enumerate()
            {
                let p = AlignParams {
                    method,
                    ..Default::default()
                };
                let f = fit_view(&x, &y, &p).unwrap();
                // Error of the aligned inverse depth at the mid prior value.
                err[k] += ((f.scale * 0.5 + f.shift) - (s * 0.5 + t)).abs() / (s * 0.5 + t);
            }
        }
        let (mm, rl) = (err[0] / 20.0, err[1] / 20.0);
        eprintln!("mean relative error at x = 0.5: median-mad {mm:.5}, robust-lstsq {rl:.5}");
        assert!(rl < 0.01, "robust-lstsq mean relative error {rl}");
        assert!(rl * 5.0 < mm, "robust {rl} vs median-mad {mm}");
    }

    #[test]
    fn robust_fit_reports_inliers() {
        let (x, y) = synthetic(400, 0.37, 0.05, 0.002, 0.25, 7);
        let f = fit_view(&x, &y, &AlignParams::default()).unwrap();
        assert!((250..=330).contains(&f.inliers), "{f:?}");
        assert!(f.residual_rms < 0.004, "{f:?}");
    }

    #[test]
    fn hierarchical_3dgs_preconditions() {
        let p = AlignParams::default();
        let (x, y) = synthetic(10, 0.37, 0.05, 0.0, 0.0, 1);
        assert_eq!(
            fit_view(&x, &y, &p),
            Err(DropReason::TooFewPoints {
                points: 10,
                min_points: 10
            })
        );
        let x: Vec<f64> = (0..20).map(|i| i as f64 / 20.0).collect();
        let y = vec![0.5; 20];
        assert!(matches!(
            fit_view(&x, &y, &p),
            Err(DropReason::NarrowRange { .. })
        ));
        let y: Vec<f64> = (0..20).map(|i| i as f64).collect();
        let flat = vec![0.3; 20];
        for method in [AlignMethod::MedianMad, AlignMethod::RobustLstsq] {
            let p = AlignParams {
                method,
                ..p.clone()
            };
            assert_eq!(fit_view(&flat, &y, &p), Err(DropReason::FlatPrior));
        }
        // A prior ordered against the SfM depths (a depth map given as
        // inverse depth) has a negative scale.
        let yneg: Vec<f64> = x.iter().map(|v| 1.0 - v).collect();
        assert!(matches!(
            fit_view(&x, &yneg, &p),
            Err(DropReason::NonPositiveScale { .. })
        ));
    }

    #[test]
    fn deterministic() {
        let (x, y) = synthetic(300, 0.2, 0.1, 0.01, 0.3, 3);
        let p = AlignParams::default();
        assert_eq!(fit_view(&x, &y, &p), fit_view(&x, &y, &p));
    }

    #[test]
    fn scale_outlier_views_are_flagged_with_reason() {
        let scales = [Some(1.0), Some(1.1), None, Some(0.9), Some(6.0), Some(0.1)];
        let (median, v) = scale_outliers(&scales, 0.2, 5.0);
        assert_eq!(median, Some(1.0));
        assert!(v[..4].iter().all(Option::is_none));
        assert!(matches!(v[4], Some(DropReason::ScaleOutlier { ratio, .. }) if ratio == 6.0));
        assert!(v[5].is_some());
        let msg = v[4].as_ref().unwrap().to_string();
        assert!(msg.contains("outside [0.2, 5]"), "{msg}");
    }

    #[test]
    fn median_matches_numpy_for_even_lengths() {
        assert_eq!(median_in_place(&mut [3.0, 1.0, 2.0, 10.0]), 2.5);
        assert_eq!(median_in_place(&mut [3.0, 1.0, 2.0]), 2.0);
    }
}
