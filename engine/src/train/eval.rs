//! Held-out scoring during and after training: mean PSNR and SSIM (3DGS
//! conventions: data range 1, the render clamped to `[0, 1]`, SSIM with an
//! 11×11 Gaussian window, zero padded) of a model over views.

use super::trainer::TrainView;
use crate::gaussians::Gaussians;
use crate::metrics::image::view_scores;
use crate::metrics::psnr::psnr_from_mse;
use crate::raster::{RasterError, Rasterizer, RenderOptions};

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Raster(#[from] RasterError),
    /// The render and the view's image cannot be compared (their sizes
    /// differ: the camera does not describe the image).
    #[error("view '{view}': {msg}")]
    Score { view: String, msg: String },
}

/// A PSNR of identical images is capped at this MSE's (120 dB), so a mean
/// over views stays finite.
const MIN_MSE: f64 = 1e-12;

/// Mean test PSNR (dB) and SSIM of `model` over `views` on `background`;
/// `NaN` for no views.
pub fn mean_psnr_ssim<R: Rasterizer + ?Sized>(
    raster: &R,
    model: &Gaussians,
    views: &[TrainView],
    background: [f32; 3],
) -> Result<(f64, f64), EvalError> {
    if views.is_empty() {
        return Ok((f64::NAN, f64::NAN));
    }
    let opts = RenderOptions {
        background,
        ..RenderOptions::default()
    };
    let (mut psnr, mut s) = (0.0, 0.0);
    for v in views {
        let (mut out, _) = raster.forward(model, &v.camera, &opts)?;
        out.rgb.data.iter_mut().for_each(|x| *x = x.clamp(0.0, 1.0));
        let scores = view_scores(&out.rgb, &v.image, None).map_err(|msg| EvalError::Score {
            view: v.name.clone(),
            msg,
        })?;
        psnr += scores.psnr.min(psnr_from_mse(MIN_MSE));
        s += scores.ssim;
    }
    let n = views.len() as f64;
    Ok((psnr / n, s / n))
}
