//! The oracle row of the geometry scores: the mesh extraction the model's
//! mesh went through ([`Extraction`]: TSDF fusion with the same voxel,
//! truncation and depth cut-off, marching cubes, the same clean-up), run
//! on the exact depth maps of the same views and scored by the same
//! protocol ([`evaluate_mesh`], same crop, dTau and sampling). Its F1 is
//! the most the meshing and the evaluation allow a perfect depth to reach;
//! `F1 / F1_oracle` is the share of that ceiling the model reaches.
//!
//! Contract: views are fused in the order given, each depth map `H × W`
//! z-depth at pixel centres with 0 where nothing was seen (the synthetic
//! city's sky), exactly what the fused rendered depth is. The result is a
//! pure function of the extraction, the cameras, the depth maps and the
//! evaluation options.

use super::geometry::{GeometryError, GeometryEvalOptions, GeometryReport, Point, evaluate_mesh};
use crate::camera::Camera;
use crate::mesh::fusion::{ExtractedMesh, Extraction};
use crate::mesh::tsdf::{TsdfError, TsdfVolume};

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum OracleError {
    #[error(transparent)]
    Fusion(#[from] TsdfError),
    #[error("no exact depth map was fused")]
    NoViews,
    #[error("the oracle mesh is empty after clean-up ({0} raw triangles)")]
    Empty(usize),
    #[error(transparent)]
    Geometry(#[from] GeometryError),
}

/// Exact depth maps being fused with a mesh's [`Extraction`].
pub struct OracleFusion {
    extraction: Extraction,
    volume: TsdfVolume,
    views: usize,
}

/// The oracle mesh and its scores.
#[derive(Clone, Debug, PartialEq)]
pub struct Oracle {
    pub mesh: ExtractedMesh,
    pub views: usize,
    pub report: GeometryReport,
}

impl OracleFusion {
    pub fn new(extraction: Extraction) -> Result<OracleFusion, OracleError> {
        Ok(OracleFusion {
            volume: extraction.volume()?,
            extraction,
            views: 0,
        })
    }

    /// Fuses the exact depth of one view (no colour: only the geometry is
    /// scored).
    pub fn add(&mut self, camera: &Camera, depth: &[f32]) -> Result<(), OracleError> {
        self.volume.integrate(camera, depth, None)?;
        self.views += 1;
        Ok(())
    }

    /// Extracts the mesh as the mesh stage does.
    pub fn extract(&self) -> Result<ExtractedMesh, OracleError> {
        if self.views == 0 {
            return Err(OracleError::NoViews);
        }
        let m = self.extraction.extract(&self.volume);
        if m.mesh.triangles.is_empty() {
            return Err(OracleError::Empty(m.raw_triangles));
        }
        Ok(m)
    }

    /// Extracts and scores the oracle mesh against `gt` with `opts` (the
    /// options the model's mesh is scored with).
    pub fn score(&self, gt: &[Point], opts: &GeometryEvalOptions) -> Result<Oracle, OracleError> {
        let mesh = self.extract()?;
        let report = evaluate_mesh(&mesh.mesh, gt, opts)?;
        Ok(Oracle {
            mesh,
            views: self.views,
            report,
        })
    }
}

/// `F1 / F1_oracle`, absent when the oracle scores 0 (nothing to compare
/// against).
pub fn f1_over_oracle(f1: f64, oracle_f1: f64) -> Option<f64> {
    (oracle_f1 > 0.0 && f1.is_finite()).then(|| f1 / oracle_f1)
}

#[cfg(test)]
mod tests {
    use glam::DVec3;

    use super::*;
    use crate::camera::{Intrinsics, Pose};
    use crate::mesh::postprocess::CleanupOptions;
    use crate::mesh::tsdf::TsdfParams;

    /// A camera at `eye` looking straight down (−z) at the plane z = 0.
    fn nadir(eye: DVec3) -> Camera {
        // World → camera: x right = +x, y down = −y, z forward = −z.
        let r = glam::DMat3::from_cols(
            DVec3::new(1.0, 0.0, 0.0),
            DVec3::new(0.0, -1.0, 0.0),
            DVec3::new(0.0, 0.0, -1.0),
        )
        .transpose();
        let t = -(r * eye);
        Camera {
            intrinsics: Intrinsics {
                width: 64,
                height: 48,
                fx: 40.0,
                fy: 40.0,
                cx: 32.0,
                cy: 24.0,
            },
            pose: Pose::from_rotation_translation(r, t),
        }
    }

    #[test]
    fn exact_depth_of_a_plane_scores_one_within_the_seen_patch() {
        let cam = nadir(DVec3::new(0.0, 0.0, 10.0));
        // Every pixel sees the ground 10 m below.
        let depth = vec![10.0_f32; 64 * 48];
        let extraction = Extraction {
            tsdf: TsdfParams {
                voxel_length: 0.1,
                sdf_trunc: 0.5,
                depth_trunc: 30.0,
            },
            cleanup: CleanupOptions::default(),
        };
        let mut fusion = OracleFusion::new(extraction).unwrap();
        assert_eq!(fusion.extract().unwrap_err(), OracleError::NoViews);
        fusion.add(&cam, &depth).unwrap();
        // GT: the patch the camera sees (±8 m × ±6 m at 10 m), a bit inside it.
        let mut gt = Vec::new();
        for i in 0..150 {
            for j in 0..110 {
                gt.push([-7.45 + i as f64 * 0.1, -5.45 + j as f64 * 0.1, 0.0]);
            }
        }
        let opts = GeometryEvalOptions {
            dtau: Some(0.15),
            ..Default::default()
        };
        let o = fusion.score(&gt, &opts).unwrap();
        assert_eq!(o.views, 1);
        assert!(o.report.recall > 0.99, "{:?}", o.report);
        // The mesh reaches the edge of the view, beyond the GT patch.
        assert!(
            o.report.precision > 0.8 && o.report.precision < 0.99,
            "{:?}",
            o.report
        );
        assert_eq!(f1_over_oracle(o.report.f1 / 2.0, o.report.f1), Some(0.5));
        assert_eq!(f1_over_oracle(0.3, 0.0), None);
    }
}
