//! Seamlessness check of a merged model: does the image get worse where
//! block boundaries project into it?
//!
//! Every pixel's surface point (back-projected from a z-depth map) is put in
//! its block by [`Layout::block_of`] — the same rule that decided ownership
//! and the merge — so the *projected block boundary* is where neighbouring
//! pixels see surface points of different blocks. The boundary band is
//! every pixel within `radius` pixels of such a change; the rest of the
//! pixels that see a surface are "away". Pixels without depth (sky,
//! nothing rendered) belong to no block and to neither region: the sky is
//! modelled by no block, and counting it in "away" would only measure the
//! sky. PSNR is computed on each region's pooled squared error (data
//! range 1, like the view PSNR), capped at [`PSNR_CAP_DB`] so that exact
//! regions stay finite and JSON-representable.
//!
//! [`SeamCheck`] runs the check on a test view. Its surface depth is the
//! scene's GT depth where there is one (independent of the model being
//! judged), else the model's rendered depth where it is opaque. With a
//! reference model (one that was never partitioned) the same band and away
//! pixels are scored on it too, so a band that is hard for any model is not
//! mistaken for a seam.

use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::Layout;
use crate::camera::Camera;
use crate::gaussians::Gaussians;
use crate::image::ImageF32;
use crate::metrics::psnr::psnr_from_mse;
use crate::raster::{CpuRasterizer, Rasterizer, RenderOptions, RenderOutputs};

/// PSNR of a region with no error.
pub const PSNR_CAP_DB: f64 = 100.0;

/// How the band is drawn and when a view counts as straddling a boundary.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeamOptions {
    /// Half-width of the band in pixels.
    pub radius_px: f64,
    /// A view straddles a boundary when both its band and its away region
    /// hold at least this fraction of its pixels.
    pub min_fraction: f64,
}

impl SeamOptions {
    /// The band for an image `width` pixels wide: `fraction × width`, at
    /// least 1.5 px, so the band covers the same part of the view at any
    /// resolution.
    pub fn for_width(width: usize, fraction: f64) -> SeamOptions {
        SeamOptions {
            radius_px: (fraction * width as f64).max(1.5),
            min_fraction: 0.01,
        }
    }
}

/// Band vs away scores of one view.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeamScore {
    pub band_pixels: usize,
    pub away_pixels: usize,
    pub psnr_band: f64,
    pub psnr_away: f64,
}

/// The block of the surface point under every pixel (row-major), or `None`
/// where `depth` (camera z, one channel) is not positive.
pub fn pixel_blocks(layout: &Layout, camera: &Camera, depth: &ImageF32) -> Vec<Option<usize>> {
    let r_t = camera.pose.rotation().transpose();
    let t = camera.pose.translation();
    let (w, h) = (depth.width, depth.height);
    let mut out = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let d = depth.data[(y * w + x) * depth.channels] as f64;
            out.push((d > 0.0 && d.is_finite()).then(|| {
                let p_cam: DVec3 = camera.ray_camera(x as f64 + 0.5, y as f64 + 0.5) * d;
                layout.block_of(r_t * (p_cam - t))
            }));
        }
    }
    out
}

/// Pixels within `radius` pixels (Euclidean, centre to centre) of a
/// projected block boundary: a pixel whose right or lower neighbour sees a
/// different block. Both pixels of such a pair are boundary pixels.
pub fn boundary_band(blocks: &[Option<usize>], width: usize, radius: f64) -> Vec<bool> {
    let height = blocks.len().checked_div(width).unwrap_or(0);
    let mut edge = vec![false; blocks.len()];
    for y in 0..height {
        for x in 0..width {
            let i = y * width + x;
            let Some(a) = blocks[i] else { continue };
            for j in [
                (x + 1 < width).then_some(i + 1),
                (y + 1 < height).then_some(i + width),
            ]
            .into_iter()
            .flatten()
            {
                if blocks[j].is_some_and(|b| b != a) {
                    edge[i] = true;
                    edge[j] = true;
                }
            }
        }
    }
    let r = radius.max(0.0);
    let ri = r.floor() as isize;
    let mut band = vec![false; blocks.len()];
    for (i, _) in edge.iter().enumerate().filter(|(_, e)| **e) {
        let (x0, y0) = ((i % width) as isize, (i / width) as isize);
        for dy in -ri..=ri {
            for dx in -ri..=ri {
                let (x, y) = (x0 + dx, y0 + dy);
                if x < 0 || y < 0 || x >= width as isize || y >= height as isize {
                    continue;
                }
                if ((dx * dx + dy * dy) as f64) <= r * r {
                    band[y as usize * width + x as usize] = true;
                }
            }
        }
    }
    band
}

fn psnr_of(sum_sq: f64, samples: usize) -> f64 {
    psnr_from_mse(sum_sq / samples.max(1) as f64).min(PSNR_CAP_DB)
}

/// The seamlessness check of a model over test views.
pub struct SeamCheck {
    pub layout: Layout,
    /// Band half-width as a fraction of the image width.
    pub band_fraction: f64,
    /// A model that was never partitioned, scored on the same pixels.
    pub reference: Option<Gaussians>,
    /// How the reference is rendered (as the model was).
    pub render: RenderOptions,
}

/// What [`SeamCheck::score_view`] found for one view.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SeamOutcome {
    Straddles {
        score: SeamScore,
        /// The reference model on the same band and away pixels.
        reference: Option<SeamScore>,
    },
    /// The view sees (almost) only one block.
    OneBlock,
}

impl SeamCheck {
    /// Scores `render` of `camera` against `truth`; `gt_depth` is the
    /// scene's z-depth at the render's size, if it has one. Also returns
    /// where the surface depth came from: `"gt"` or `"rendered"`.
    pub fn score_view(
        &self,
        camera: &Camera,
        render: &RenderOutputs,
        truth: &ImageF32,
        gt_depth: Option<ImageF32>,
    ) -> Result<(SeamOutcome, &'static str), String> {
        let (depth, source) = match gt_depth {
            Some(d) => (d, "gt"),
            None => (opaque_depth(&render.depth, &render.alpha), "rendered"),
        };
        let blocks = pixel_blocks(&self.layout, camera, &depth);
        let o = SeamOptions::for_width(render.rgb.width, self.band_fraction);
        let Some(score) = seam_score(&render.rgb, truth, &blocks, &o)? else {
            return Ok((SeamOutcome::OneBlock, source));
        };
        // The reference's band and away masks are the same pixels: they
        // depend only on `blocks`.
        let reference = match &self.reference {
            Some(model) => {
                let (r, _) = CpuRasterizer
                    .forward(model, camera, &self.render)
                    .map_err(|e| format!("rendering the reference model: {e}"))?;
                seam_score(&r.rgb, truth, &blocks, &o)?
            }
            None => None,
        };
        Ok((SeamOutcome::Straddles { score, reference }, source))
    }
}

/// The rendered z-depth where the model is opaque enough (accumulated
/// opacity ≥ 0.5) to have a surface, 0 elsewhere.
fn opaque_depth(depth: &ImageF32, alpha: &ImageF32) -> ImageF32 {
    let mut d = depth.clone();
    for (x, &a) in d.data.iter_mut().zip(&alpha.data) {
        if a < 0.5 {
            *x = 0.0;
        }
    }
    d
}

/// Band and away PSNR of `render` against `reference` (same size, RGB) for
/// the per-pixel blocks `blocks`; `None` when the view does not straddle a
/// boundary (see [`SeamOptions::min_fraction`]).
pub fn seam_score(
    render: &ImageF32,
    reference: &ImageF32,
    blocks: &[Option<usize>],
    opts: &SeamOptions,
) -> Result<Option<SeamScore>, String> {
    let (w, h) = (render.width, render.height);
    if (reference.width, reference.height) != (w, h)
        || blocks.len() != w * h
        || render.channels != reference.channels
    {
        return Err(format!(
            "seam check: render {w}×{h}×{}, reference {}×{}×{}, block map of {} pixels do not match",
            render.channels,
            reference.width,
            reference.height,
            reference.channels,
            blocks.len()
        ));
    }
    let band = boundary_band(blocks, w, opts.radius_px);
    let c = render.channels;
    let (mut sq, mut n) = ([0.0f64; 2], [0usize; 2]);
    for (i, (block, in_band)) in blocks.iter().zip(&band).enumerate() {
        if block.is_none() {
            continue;
        }
        let region = usize::from(!in_band);
        n[region] += 1;
        for k in 0..c {
            let d = (render.data[i * c + k] - reference.data[i * c + k]) as f64;
            sq[region] += d * d;
        }
    }
    let min = (opts.min_fraction * (w * h) as f64).ceil().max(1.0) as usize;
    if n[0] < min || n[1] < min {
        return Ok(None);
    }
    Ok(Some(SeamScore {
        band_pixels: n[0],
        away_pixels: n[1],
        psnr_band: psnr_of(sq[0], n[0] * c),
        psnr_away: psnr_of(sq[1], n[1] * c),
    }))
}

#[cfg(test)]
mod tests {
    use super::super::two_block_test_layout as layout;
    use super::*;
    use crate::camera::{Intrinsics, Pose};

    /// A camera 10 m above the origin looking straight down (OpenCV frame:
    /// camera z = −world z, camera x = world x, camera y = −world y).
    fn nadir(w: u32, h: u32) -> Camera {
        let r = glam::DMat3::from_cols(
            DVec3::new(1.0, 0.0, 0.0),
            DVec3::new(0.0, -1.0, 0.0),
            DVec3::new(0.0, 0.0, -1.0),
        );
        Camera {
            intrinsics: Intrinsics {
                width: w,
                height: h,
                fx: w as f64,
                fy: w as f64,
                cx: w as f64 / 2.0,
                cy: h as f64 / 2.0,
            },
            pose: Pose::from_rotation_translation(r, -(r * DVec3::new(0.0, 0.0, 10.0))),
        }
    }

    #[test]
    fn the_block_boundary_projects_to_the_image_centre_column() {
        let (w, h) = (32, 8);
        let cam = nadir(w, h);
        let mut depth = ImageF32::zeros(w as usize, h as usize, 1);
        depth.data.fill(10.0);
        // The top row sees the sky.
        depth.data[..w as usize].fill(0.0);
        let blocks = pixel_blocks(&layout(), &cam, &depth);
        for y in 0..h as usize {
            for x in 0..w as usize {
                let want = (y > 0).then_some(usize::from(x >= 16));
                assert_eq!(blocks[y * w as usize + x], want, "pixel ({x}, {y})");
            }
        }
        let band = boundary_band(&blocks, w as usize, 2.0);
        // Boundary pixels are columns 15 and 16; radius 2 adds two each side.
        for y in 1..h as usize {
            for x in 0..w as usize {
                assert_eq!(
                    band[y * w as usize + x],
                    (13..=18).contains(&x),
                    "({x}, {y})"
                );
            }
        }
        // Sky next to ground is no block boundary: row 0 is only in the band
        // where the disc of a row-1 boundary pixel reaches it.
        assert!(!band[5]);
    }

    #[test]
    fn error_only_along_the_boundary_lowers_only_the_band() {
        let (w, h) = (40, 20);
        let cam = nadir(w, h);
        let mut depth = ImageF32::zeros(w as usize, h as usize, 1);
        depth.data.fill(10.0);
        let blocks = pixel_blocks(&layout(), &cam, &depth);
        let reference = ImageF32::from_vec(
            w as usize,
            h as usize,
            3,
            (0..w * h * 3).map(|i| (i % 7) as f32 / 7.0).collect(),
        );
        let mut render = reference.clone();
        // A seam: columns 19 and 20 off by 0.1, everything else exact.
        for y in 0..h as usize {
            for x in 19..=20 {
                for v in render.pixel_mut(x, y) {
                    *v += 0.1;
                }
            }
        }
        let opts = SeamOptions {
            radius_px: 3.0,
            min_fraction: 0.01,
        };
        let s = seam_score(&render, &reference, &blocks, &opts)
            .unwrap()
            .expect("straddles");
        // Band = columns 16..=23 (8 of 40); 2 of its 8 columns are off by
        // 0.1 in every channel: MSE = 0.01 · 2/8, PSNR = 20 + 10·log10(4).
        assert_eq!(s.band_pixels, 8 * h as usize);
        assert_eq!(s.away_pixels, 32 * h as usize);
        assert!(
            (s.psnr_band - (20.0 + 10.0 * 4f64.log10())).abs() < 1e-4,
            "{s:?}"
        );
        assert_eq!(s.psnr_away, PSNR_CAP_DB);

        // The same error away from the boundary leaves the band exact.
        let mut far = reference.clone();
        for y in 0..h as usize {
            for v in far.pixel_mut(2, y) {
                *v += 0.1;
            }
        }
        let s = seam_score(&far, &reference, &blocks, &opts)
            .unwrap()
            .unwrap();
        assert_eq!(s.psnr_band, PSNR_CAP_DB);
        assert!(s.psnr_away < 40.0);
    }

    #[test]
    fn a_view_inside_one_block_does_not_straddle() {
        let (w, h) = (16, 16);
        let blocks = vec![Some(1); w * h];
        let img = ImageF32::zeros(w, h, 3);
        let opts = SeamOptions::for_width(w, 0.05);
        assert_eq!(seam_score(&img, &img, &blocks, &opts).unwrap(), None);
        let e = seam_score(&img, &img, &blocks[1..], &opts).unwrap_err();
        assert!(e.contains("do not match"), "{e}");
    }
}
