//! The rendering metrics of one test view in one call, with the evaluation
//! conventions of the 3DGS family: PSNR with data range 1, SSIM with the
//! zero-padded 11×11 Gaussian window (`crate::loss::ssim`, shared with the
//! training loss), LPIPS(alex) when its weights are available.

use serde::{Deserialize, Serialize};

use super::lpips::AlexLpips;
use super::psnr::psnr;
use crate::camera::Camera;
use crate::gaussians::Gaussians;
use crate::image::ImageF32;
use crate::loss::ssim::{SsimConvention, ssim};
use crate::raster::{CpuRasterizer, Rasterizer, RenderOptions, RenderOutputs};

/// Scores of a rendering against its reference. `psnr` is `+∞` for
/// identical images; `lpips` is `None` when no network was given.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ViewScores {
    pub psnr: f64,
    pub ssim: f64,
    pub lpips: Option<f64>,
}

impl ViewScores {
    /// The scores by name, the non-finite ones (a perfect view's PSNR) left
    /// out, for formats without infinity such as JSON.
    pub fn finite(&self) -> Vec<(&'static str, f64)> {
        [("psnr", self.psnr), ("ssim", self.ssim)]
            .into_iter()
            .chain(self.lpips.map(|l| ("lpips", l)))
            .filter(|(_, x)| x.is_finite())
            .collect()
    }
}

/// Renders `model` from `camera` and scores the render against `reference`.
pub fn render_and_score(
    model: &Gaussians,
    camera: &Camera,
    opts: &RenderOptions,
    reference: &ImageF32,
    lpips: Option<&AlexLpips>,
) -> Result<(RenderOutputs, ViewScores), String> {
    let (r, _) = CpuRasterizer
        .forward(model, camera, opts)
        .map_err(|e| e.to_string())?;
    let s = view_scores(&r.rgb, reference, lpips)?;
    Ok((r, s))
}

/// Compares `render` with `reference` (RGB in `[0, 1]`, same size).
pub fn view_scores(
    render: &ImageF32,
    reference: &ImageF32,
    lpips: Option<&AlexLpips>,
) -> Result<ViewScores, String> {
    let p = psnr(render, reference).map_err(|e| e.to_string())?;
    let s = ssim(render, reference, SsimConvention::ZeroPadSame).map_err(|e| e.to_string())?;
    let l = match lpips {
        Some(net) => Some(net.distance(render, reference).map_err(|e| e.to_string())?),
        None => None,
    };
    Ok(ViewScores {
        psnr: p,
        ssim: s,
        lpips: l,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identical_images_score_perfectly_and_bad_shapes_fail() {
        let a = ImageF32::from_vec(
            16,
            16,
            3,
            (0..768).map(|i| (i % 17) as f32 / 17.0).collect(),
        );
        let s = view_scores(&a, &a, None).unwrap();
        assert_eq!(s.psnr, f64::INFINITY);
        assert!((s.ssim - 1.0).abs() < 1e-6);
        assert_eq!(s.lpips, None);
        assert!(view_scores(&a, &ImageF32::zeros(8, 16, 3), None).is_err());
    }
}
