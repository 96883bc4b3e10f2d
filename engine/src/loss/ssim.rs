//! Structural similarity (SSIM) with its analytic gradient: the D-SSIM term of
//! the photometric loss *and* the SSIM evaluation metric (one implementation,
//! so training and evaluation can never disagree).
//!
//! Definition shared by every convention: an 11×11 Gaussian window with
//! σ = 1.5 (separable, taps normalised to sum 1), each channel filtered on its
//! own, `C1 = 0.01²`, `C2 = 0.03²` (data range 1), population statistics
//! `μ = w∗x`, `σx² = w∗x² − μx²`, `σxy = w∗xy − μxμy`, and the map
//! `((2μxμy + C1)(2σxy + C2)) / ((μx² + μy² + C1)(σx² + σy² + C2))`.
//! The conventions differ only at the border ([`SsimConvention`]).
//!
//! Gradient: writing the map `S` as a function of the five filtered images
//! `(μx, μy, Exx = w∗x², Eyy, Exy = w∗xy)`, the derivative of the mean map with
//! respect to `x` is `w⋆Gμ + 2x·(w⋆Gxx) + y·(w⋆Gxy)`, where `G•` are the
//! per-pixel partial derivatives (zero outside the averaged region) and `w⋆`
//! is the adjoint of the filter — for a symmetric window with zero padding
//! that is the same zero-padded filter. 'Valid' is the zero-padded map
//! restricted to pixels whose window lies inside the image, so one code path
//! (filter + region mask) serves every convention exactly.
//!
//! Filtering is separable (2 × 11 taps instead of 121) and row-parallel;
//! arithmetic is `f32` like 3DGS on the GPU (it agrees with a float64
//! reference to a few 1e-6), the final mean is accumulated in `f64`.

use rayon::prelude::*;

use crate::image::ImageF32;

/// Window radius: the window is `2·RADIUS + 1 = 11` taps wide.
pub const RADIUS: usize = 5;
/// Standard deviation of the Gaussian window in pixels.
pub const SIGMA: f64 = 1.5;
/// SSIM's stabilisers `(K1·L)²` and `(K2·L)²` for data range `L = 1`.
pub const C1: f32 = 0.01 * 0.01;
pub const C2: f32 = 0.03 * 0.03;

/// How the border is treated. All conventions share the window and constants.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SsimConvention {
    /// 3D Gaussian Splatting (`utils/loss_utils.ssim`, also its `metrics.py`):
    /// zero padding of 5 px, map of `H×W`, mean over all `H·W·C` entries.
    /// The default, so our numbers compare with published 3DGS tables.
    #[default]
    ZeroPadSame,
    /// Only windows lying fully inside the image: a `(H−10)×(W−10)` map.
    Valid,
    /// `skimage.metrics.structural_similarity(gaussian_weights=True,
    /// sigma=1.5, use_sample_covariance=False, data_range=1)`: it reflect-pads,
    /// then crops 5 px from every border before averaging, which is exactly
    /// [`SsimConvention::Valid`]; kept as its own name so callers can say
    /// which published tool they match.
    Skimage,
}

/// Why SSIM could not be computed (bad input, reported, never a panic).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SsimError {
    #[error(
        "SSIM needs images of the same shape, got {a_w}x{a_h}x{a_c} and {b_w}x{b_h}x{b_c} (resize the rendering or the reference)"
    )]
    ShapeMismatch {
        a_w: usize,
        a_h: usize,
        a_c: usize,
        b_w: usize,
        b_h: usize,
        b_c: usize,
    },
    #[error(
        "SSIM with convention {convention:?} needs images of at least 11x11 pixels, got {width}x{height}"
    )]
    TooSmall {
        convention: SsimConvention,
        width: usize,
        height: usize,
    },
    #[error("SSIM of an empty image ({width}x{height}x{channels})")]
    Empty {
        width: usize,
        height: usize,
        channels: usize,
    },
}

/// The 11 normalised 1-D taps `g[i] ∝ exp(−(i−5)²/(2σ²))`.
pub fn gaussian_taps() -> [f32; 2 * RADIUS + 1] {
    let mut g = [0f64; 2 * RADIUS + 1];
    for (i, t) in g.iter_mut().enumerate() {
        let d = i as f64 - RADIUS as f64;
        *t = (-d * d / (2.0 * SIGMA * SIGMA)).exp();
    }
    let sum: f64 = g.iter().sum();
    g.map(|t| (t / sum) as f32)
}

/// Mean SSIM of `a` against `b`.
pub fn ssim(a: &ImageF32, b: &ImageF32, convention: SsimConvention) -> Result<f64, SsimError> {
    Ok(compute(a, b, convention, false)?.0)
}

/// Mean SSIM of `a` against `b` and its gradient with respect to `a` (the
/// rendering; `b` is the reference and gets no gradient).
pub fn ssim_with_grad(
    a: &ImageF32,
    b: &ImageF32,
    convention: SsimConvention,
) -> Result<(f64, ImageF32), SsimError> {
    let (value, grad) = compute(a, b, convention, true)?;
    Ok((value, grad.expect("gradient requested")))
}

fn check(a: &ImageF32, b: &ImageF32, convention: SsimConvention) -> Result<(), SsimError> {
    if (a.width, a.height, a.channels) != (b.width, b.height, b.channels) {
        return Err(SsimError::ShapeMismatch {
            a_w: a.width,
            a_h: a.height,
            a_c: a.channels,
            b_w: b.width,
            b_h: b.height,
            b_c: b.channels,
        });
    }
    if a.data.is_empty() {
        return Err(SsimError::Empty {
            width: a.width,
            height: a.height,
            channels: a.channels,
        });
    }
    let min = 2 * RADIUS + 1;
    if convention != SsimConvention::ZeroPadSame && (a.width < min || a.height < min) {
        return Err(SsimError::TooSmall {
            convention,
            width: a.width,
            height: a.height,
        });
    }
    Ok(())
}

/// The averaged region as half-open pixel ranges `(x0, x1, y0, y1)`.
fn region(w: usize, h: usize, convention: SsimConvention) -> (usize, usize, usize, usize) {
    match convention {
        SsimConvention::ZeroPadSame => (0, w, 0, h),
        SsimConvention::Valid | SsimConvention::Skimage => (RADIUS, w - RADIUS, RADIUS, h - RADIUS),
    }
}

fn compute(
    a: &ImageF32,
    b: &ImageF32,
    convention: SsimConvention,
    want_grad: bool,
) -> Result<(f64, Option<ImageF32>), SsimError> {
    check(a, b, convention)?;
    let (w, h, c) = (a.width, a.height, a.channels);
    let filter = GaussianFilter::new(w, h, c);
    let x = &a.data;
    let y = &b.data;

    let mu_x = filter.apply(x);
    let mu_y = filter.apply(y);
    let product =
        |p: &[f32], q: &[f32]| -> Vec<f32> { p.par_iter().zip(q).map(|(&u, &v)| u * v).collect() };
    let e_xx = filter.apply(&product(x, x));
    let e_yy = filter.apply(&product(y, y));
    let e_xy = filter.apply(&product(x, y));

    let (x0, x1, y0, y1) = region(w, h, convention);
    let count = ((x1 - x0) * (y1 - y0) * c) as f64;
    let row_len = w * c;

    // Per-pixel map value and (when asked) the partial derivatives of the mean
    // map with respect to μx, Exx and Exy, zero outside the region.
    let mut g_mu = if want_grad {
        vec![0f32; x.len()]
    } else {
        Vec::new()
    };
    let mut g_xx = if want_grad {
        vec![0f32; x.len()]
    } else {
        Vec::new()
    };
    let mut g_xy = if want_grad {
        vec![0f32; x.len()]
    } else {
        Vec::new()
    };
    let inv_count = (1.0 / count) as f32;

    let row_sum = |row: usize,
                   gm: Option<&mut [f32]>,
                   gxx: Option<&mut [f32]>,
                   gxy: Option<&mut [f32]>|
     -> f64 {
        if row < y0 || row >= y1 {
            return 0.0;
        }
        let mut sum = 0f64;
        let mut grads = gm.zip(gxx).zip(gxy);
        for i in x0 * c..x1 * c {
            let k = row * row_len + i;
            let (mx, my) = (mu_x[k], mu_y[k]);
            let sxx = e_xx[k] - mx * mx;
            let syy = e_yy[k] - my * my;
            let sxy = e_xy[k] - mx * my;
            let a1 = 2.0 * mx * my + C1;
            let a2 = 2.0 * sxy + C2;
            let b1 = mx * mx + my * my + C1;
            let b2 = sxx + syy + C2;
            let s = (a1 * a2) / (b1 * b2);
            sum += s as f64;
            if let Some(((gm, gxx), gxy)) = grads.as_mut() {
                // ∂S/∂μx|σ, ∂S/∂σx², ∂S/∂σxy, then change variables to
                // (μx, Exx, Exy): σx² = Exx − μx², σxy = Exy − μxμy.
                let d_mu_sigma = 2.0 * my * a2 / (b1 * b2) - s * 2.0 * mx / b1;
                let d_sxx = -s / b2;
                let d_sxy = 2.0 * a1 / (b1 * b2);
                gm[i] = inv_count * (d_mu_sigma - 2.0 * mx * d_sxx - my * d_sxy);
                gxx[i] = inv_count * d_sxx;
                gxy[i] = inv_count * d_sxy;
            }
        }
        sum
    };

    let total: f64 = if want_grad {
        g_mu.par_chunks_mut(row_len)
            .zip(g_xx.par_chunks_mut(row_len))
            .zip(g_xy.par_chunks_mut(row_len))
            .enumerate()
            .map(|(row, ((gm, gxx), gxy))| row_sum(row, Some(gm), Some(gxx), Some(gxy)))
            .collect::<Vec<f64>>()
            .iter()
            .sum()
    } else {
        (0..h)
            .into_par_iter()
            .map(|row| row_sum(row, None, None, None))
            .collect::<Vec<f64>>()
            .iter()
            .sum()
    };
    // Summing per-row partials in row order keeps the result independent of
    // the thread count (deterministic bits).
    let value = total / count;
    if !want_grad {
        return Ok((value, None));
    }
    let f_mu = filter.apply(&g_mu);
    let f_xx = filter.apply(&g_xx);
    let f_xy = filter.apply(&g_xy);
    let grad: Vec<f32> = (0..x.len())
        .into_par_iter()
        .map(|i| f_mu[i] + 2.0 * x[i] * f_xx[i] + y[i] * f_xy[i])
        .collect();
    Ok((value, Some(ImageF32::from_vec(w, h, c, grad))))
}

/// Separable zero-padded 'same' Gaussian filter over an HWC image. Being
/// symmetric with zero padding, it is its own adjoint, which the backward
/// pass relies on.
struct GaussianFilter {
    taps: [f32; 2 * RADIUS + 1],
    width: usize,
    height: usize,
    channels: usize,
}

impl GaussianFilter {
    fn new(width: usize, height: usize, channels: usize) -> GaussianFilter {
        GaussianFilter {
            taps: gaussian_taps(),
            width,
            height,
            channels,
        }
    }

    fn apply(&self, src: &[f32]) -> Vec<f32> {
        let row_len = self.width * self.channels;
        let c = self.channels as isize;
        let r = RADIUS as isize;
        // Horizontal pass: each tap is a shifted multiply-add over the whole
        // row, which the compiler vectorises; zero padding falls out of the
        // clipped index range.
        let mut tmp = vec![0f32; src.len()];
        tmp.par_chunks_mut(row_len)
            .zip(src.par_chunks(row_len))
            .for_each(|(out, row)| {
                let len = row_len as isize;
                for (k, &t) in self.taps.iter().enumerate() {
                    let off = (k as isize - r) * c;
                    let lo = (-off).max(0);
                    let hi = (len - off).min(len);
                    if lo >= hi {
                        continue;
                    }
                    let (lo, hi) = (lo as usize, hi as usize);
                    let shifted = &row[(lo as isize + off) as usize..(hi as isize + off) as usize];
                    for (o, &v) in out[lo..hi].iter_mut().zip(shifted) {
                        *o += t * v;
                    }
                }
            });
        // Vertical pass: whole rows times a tap, accumulated per output row.
        let mut out = vec![0f32; src.len()];
        let height = self.height as isize;
        out.par_chunks_mut(row_len)
            .enumerate()
            .for_each(|(yo, orow)| {
                for (k, &t) in self.taps.iter().enumerate() {
                    let yi = yo as isize + k as isize - r;
                    if yi < 0 || yi >= height {
                        continue;
                    }
                    let irow = &tmp[yi as usize * row_len..(yi as usize + 1) * row_len];
                    for (o, &v) in orow.iter_mut().zip(irow) {
                        *o += t * v;
                    }
                }
            });
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_image(w: usize, h: usize, c: usize, seed: u64) -> ImageF32 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let data = (0..w * h * c).map(|_| rng.random::<f32>()).collect();
        ImageF32::from_vec(w, h, c, data)
    }

    /// Direct 2-D definition in f64, no separability, no shared code.
    fn naive(a: &ImageF32, b: &ImageF32, valid: bool) -> f64 {
        let g = gaussian_taps();
        let (w, h, c) = (a.width as isize, a.height as isize, a.channels);
        let at = |img: &ImageF32, x: isize, y: isize, ch: usize| -> f64 {
            if x < 0 || y < 0 || x >= w || y >= h {
                0.0
            } else {
                img.pixel(x as usize, y as usize)[ch] as f64
            }
        };
        let (mut sum, mut cnt) = (0.0, 0.0);
        let r = RADIUS as isize;
        for y in 0..h {
            for x in 0..w {
                if valid && (x < r || y < r || x >= w - r || y >= h - r) {
                    continue;
                }
                for ch in 0..c {
                    let (mut mx, mut my, mut xx, mut yy, mut xy) = (0.0, 0.0, 0.0, 0.0, 0.0);
                    for j in -r..=r {
                        for i in -r..=r {
                            let wt = g[(i + r) as usize] as f64 * g[(j + r) as usize] as f64;
                            let va = at(a, x + i, y + j, ch);
                            let vb = at(b, x + i, y + j, ch);
                            mx += wt * va;
                            my += wt * vb;
                            xx += wt * va * va;
                            yy += wt * vb * vb;
                            xy += wt * va * vb;
                        }
                    }
                    let (c1, c2) = (1e-4, 9e-4);
                    let s = ((2.0 * mx * my + c1) * (2.0 * (xy - mx * my) + c2))
                        / ((mx * mx + my * my + c1) * (xx - mx * mx + yy - my * my + c2));
                    sum += s;
                    cnt += 1.0;
                }
            }
        }
        sum / cnt
    }

    #[test]
    fn taps_are_normalised_and_symmetric() {
        let g = gaussian_taps();
        assert!((g.iter().map(|&t| t as f64).sum::<f64>() - 1.0).abs() < 1e-6);
        for i in 0..=RADIUS {
            assert_eq!(g[i], g[2 * RADIUS - i]);
        }
        assert!(g[RADIUS] > g[RADIUS - 1]);
    }

    #[test]
    fn matches_direct_definition_in_every_convention() {
        let a = random_image(23, 17, 3, 1);
        let b = random_image(23, 17, 3, 2);
        for (conv, valid) in [
            (SsimConvention::ZeroPadSame, false),
            (SsimConvention::Valid, true),
            (SsimConvention::Skimage, true),
        ] {
            let got = ssim(&a, &b, conv).unwrap();
            let want = naive(&a, &b, valid);
            assert!((got - want).abs() < 2e-6, "{conv:?}: {got} vs {want}");
        }
    }

    #[test]
    fn identical_images_score_one() {
        let a = random_image(16, 12, 3, 3);
        for conv in [SsimConvention::ZeroPadSame, SsimConvention::Valid] {
            assert!((ssim(&a, &a, conv).unwrap() - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let a = random_image(14, 13, 3, 4);
        let b = random_image(14, 13, 3, 5);
        for conv in [SsimConvention::ZeroPadSame, SsimConvention::Valid] {
            let (_, grad) = ssim_with_grad(&a, &b, conv).unwrap();
            // f64 reference so the finite difference is not f32 noise.
            let mut rng = ChaCha8Rng::seed_from_u64(6);
            for _ in 0..25 {
                let idx = rng.random_range(0..a.data.len());
                let eps = 1e-3f32;
                let mut ap = a.clone();
                ap.data[idx] += eps;
                let mut am = a.clone();
                am.data[idx] -= eps;
                let valid = conv != SsimConvention::ZeroPadSame;
                let fd = (naive(&ap, &b, valid) - naive(&am, &b, valid)) / (2.0 * eps as f64);
                let an = grad.data[idx] as f64;
                assert!(
                    (fd - an).abs() < 1e-5 + 1e-3 * fd.abs(),
                    "{conv:?} idx {idx}: analytic {an} vs fd {fd}"
                );
            }
        }
    }

    #[test]
    fn valid_border_pixels_still_get_gradient_through_windows() {
        // A border pixel is not a window centre in 'valid' but lies inside
        // interior windows, so its gradient is non-zero.
        let a = random_image(12, 12, 1, 7);
        let b = random_image(12, 12, 1, 8);
        let (_, g) = ssim_with_grad(&a, &b, SsimConvention::Valid).unwrap();
        assert!(g.data[0] != 0.0);
    }

    #[test]
    fn bad_inputs_are_errors() {
        let a = random_image(12, 12, 3, 9);
        let b = random_image(12, 11, 3, 9);
        assert!(matches!(
            ssim(&a, &b, SsimConvention::ZeroPadSame),
            Err(SsimError::ShapeMismatch { .. })
        ));
        let small = random_image(8, 8, 3, 9);
        assert!(matches!(
            ssim(&small, &small, SsimConvention::Valid),
            Err(SsimError::TooSmall { .. })
        ));
        // The zero-padded convention is defined for any size.
        assert!(ssim(&small, &small, SsimConvention::ZeroPadSame).is_ok());
        let empty = ImageF32::zeros(0, 0, 3);
        assert!(matches!(
            ssim(&empty, &empty, SsimConvention::ZeroPadSame),
            Err(SsimError::Empty { .. })
        ));
    }
}
