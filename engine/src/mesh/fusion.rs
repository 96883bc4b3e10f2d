//! Glue between the rasteriser and TSDF fusion: which depth of a render
//! goes into the volume (intersection `D̂` or median), masked where the
//! model is too transparent to trust, the default fusion parameters for a
//! scene, and [`Extraction`]: everything besides the depth maps that
//! decides the mesh, so the same extraction can be rerun on other depth
//! (the oracle of `crate::metrics::oracle` runs it on exact depth).

use serde::{Deserialize, Serialize};

use super::TriangleMesh;
use super::postprocess::{CleanupOptions, CleanupReport, clean_mesh};
use super::tsdf::{TsdfError, TsdfParams, TsdfVolume};
use crate::camera::Camera;
use crate::gaussians::Gaussians;
use crate::image::ImageF32;
use crate::raster::{RasterError, Rasterizer, RenderOptions};

/// Which rendered depth is fused.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DepthSource {
    /// UrbanGS' intersection depth `D̂ = Σ wᵢ dᵢ / A`.
    Intersection,
    /// First depth where the accumulated opacity reaches 0.5 (robust to
    /// semi-transparent floaters in front of the surface).
    Median,
}

impl std::str::FromStr for DepthSource {
    type Err = String;
    fn from_str(s: &str) -> Result<DepthSource, String> {
        match s {
            "intersection" => Ok(DepthSource::Intersection),
            "median" => Ok(DepthSource::Median),
            other => Err(format!(
                "unknown depth '{other}'; choose intersection or median"
            )),
        }
    }
}

impl std::fmt::Display for DepthSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            DepthSource::Intersection => "intersection",
            DepthSource::Median => "median",
        })
    }
}

/// One view ready for [`super::tsdf::TsdfVolume::integrate`].
pub struct FusionFrame {
    /// `H × W` z-depth, 0 where masked.
    pub depth: Vec<f32>,
    /// Un-premultiplied RGB (`C / A`), so partly covered pixels do not
    /// darken the mesh towards the background.
    pub color: ImageF32,
    /// Pixels that kept a depth.
    pub valid: usize,
}

/// Renders `camera` and keeps the depth only where the accumulated opacity
/// reaches `alpha_min` (below it the normalised depth is an average over
/// little evidence, and fusing it carves or adds phantom surface).
pub fn render_fusion_frame<R: Rasterizer>(
    rasterizer: &R,
    gaussians: &Gaussians,
    camera: &Camera,
    source: DepthSource,
    alpha_min: f32,
) -> Result<FusionFrame, RasterError> {
    let opts = RenderOptions {
        median_depth: source == DepthSource::Median,
        background: [0.0; 3],
        ..Default::default()
    };
    let (r, _) = rasterizer.forward(gaussians, camera, &opts)?;
    let depth_img = match source {
        DepthSource::Median => r.median_depth.as_ref().unwrap_or(&r.depth),
        DepthSource::Intersection => &r.depth,
    };
    let mut valid = 0;
    let depth: Vec<f32> = depth_img
        .data
        .iter()
        .zip(&r.alpha.data)
        .map(|(&d, &a)| {
            if a >= alpha_min && d > 0.0 && d.is_finite() {
                valid += 1;
                d
            } else {
                0.0
            }
        })
        .collect();
    let mut color = r.rgb;
    for (px, &a) in color.data.chunks_exact_mut(3).zip(&r.alpha.data) {
        if a > 0.0 {
            px.iter_mut().for_each(|c| *c = (*c / a).clamp(0.0, 1.0));
        }
    }
    Ok(FusionFrame {
        depth,
        color,
        valid,
    })
}

/// Default fusion parameters: CityGaussian's rule
/// ([`TsdfParams::from_scene_radius`]), except that the voxel is never
/// finer than one pixel seen from one scene radius away (`radius / fx`),
/// which the images cannot resolve anyway. Full-resolution city captures
/// (fx ≳ 1000 px) keep CityGaussian's `radius / 512`; small test renders
/// get a coarser voxel so fusion stays proportionate to the images.
/// `sdf_trunc` stays `5·voxel_length`.
pub fn default_params(radius: f64, median_fx: f64) -> TsdfParams {
    let mut p = TsdfParams::from_scene_radius(radius);
    if median_fx > 0.0 && median_fx.is_finite() {
        p.voxel_length = p.voxel_length.max(radius / median_fx);
        p.sdf_trunc = 5.0 * p.voxel_length;
    }
    p
}

/// [`default_params`] for fusing `cameras` (the median of their `fx`) in
/// a scene of camera extent `radius`.
pub fn default_params_for<'a>(
    radius: f64,
    cameras: impl IntoIterator<Item = &'a Camera>,
) -> TsdfParams {
    let mut fx: Vec<f64> = cameras.into_iter().map(|c| c.intrinsics.fx).collect();
    fx.sort_by(f64::total_cmp);
    default_params(radius, fx.get(fx.len() / 2).copied().unwrap_or(0.0))
}

/// How depth maps become a mesh: TSDF fusion with `tsdf`, marching cubes
/// at the zero level, then `cleanup`. The mesh stage records it in
/// `mesh.json` with the views it fused.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Extraction {
    pub tsdf: TsdfParams,
    pub cleanup: CleanupOptions,
}

/// What [`Extraction::extract`] produced.
#[derive(Clone, Debug, PartialEq)]
pub struct ExtractedMesh {
    /// The cleaned mesh.
    pub mesh: TriangleMesh,
    /// Triangles marching cubes produced before the clean-up.
    pub raw_triangles: usize,
    pub cleanup: CleanupReport,
}

impl Extraction {
    /// An empty volume to fuse views into.
    pub fn volume(&self) -> Result<TsdfVolume, TsdfError> {
        TsdfVolume::new(self.tsdf)
    }

    /// The zero level of `volume`, cleaned up.
    pub fn extract(&self, volume: &TsdfVolume) -> ExtractedMesh {
        let raw = volume.extract_mesh();
        let (mesh, cleanup) = clean_mesh(&raw, &self.cleanup);
        ExtractedMesh {
            mesh,
            raw_triangles: raw.triangles.len(),
            cleanup,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_follow_citygaussian_for_full_resolution_and_clamp_small_images() {
        let p = default_params(100.0, 2000.0);
        assert_eq!(p, TsdfParams::from_scene_radius(100.0));
        let q = default_params(100.0, 128.0);
        assert_eq!(q.depth_trunc, 200.0);
        assert!((q.voxel_length - 100.0 / 128.0).abs() < 1e-12);
        assert!((q.sdf_trunc - 5.0 * q.voxel_length).abs() < 1e-12);
    }
}
