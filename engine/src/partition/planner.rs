//! Planning a partition end to end: frame, foreground box, grid, Gaussian
//! membership, view assignment and the minimum-views rule.

use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::visibility::ssim_without_blocks;
use super::{
    BlockGrid, BlockMembers, Contraction, EdgeRule, GroundFrame, Layout, ViewReason,
    assign_gaussians, assign_views,
};
use crate::camera::Camera;
use crate::gaussians::Gaussians;
use crate::raster::RenderOptions;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanParams {
    /// Blocks per axis: `[bx, by]` (ground plane) or `[bx, by, bz]`.
    pub block_dim: Vec<usize>,
    pub edge_rule: EdgeRule,
    /// Sharing distance in contracted units (the foreground spans 2).
    pub delta_share: f64,
    /// `B_vis` threshold: assign when `SSIM(full, excluded) < 1 − ε`.
    pub epsilon: f64,
    /// Use `B_vis` at all (costs renders); `B_geo` alone otherwise.
    pub visibility: bool,
    /// Blocks with fewer views are not refined (they keep their coarse
    /// Gaussians in the merge).
    pub min_views: usize,
    /// Foreground box in the ground frame (world axes for a z-up scene);
    /// `None` = from the cameras.
    pub aabb: Option<([f64; 3], [f64; 3])>,
}

/// Everything the partition decided.
#[derive(Clone, Debug)]
pub struct PlanResult {
    pub layout: Layout,
    pub members: Vec<BlockMembers>,
    pub views: Vec<Vec<(usize, ViewReason)>>,
    pub refine: Vec<bool>,
    /// Contracted positions (ground axes first), for pictures and reports.
    pub contracted_gaussians: Vec<DVec3>,
    pub contracted_cameras: Vec<DVec3>,
}

/// Plans the partition of `gaussians` for training `cameras`.
/// `up` is the scene's estimated up direction in world coordinates.
pub fn plan(
    gaussians: &Gaussians,
    cameras: &[Camera],
    up: DVec3,
    params: &PlanParams,
    render: &RenderOptions,
    progress: impl FnMut(usize, usize),
) -> Result<PlanResult, String> {
    if cameras.is_empty() {
        return Err("no training views to partition".into());
    }
    let centres: Vec<DVec3> = cameras.iter().map(|c| c.pose.center()).collect();
    let n = gaussians.len();
    let means: Vec<DVec3> = (0..n)
        .map(|i| DVec3::from_array(gaussians.mean(i).map(f64::from)))
        .collect();
    // The world origin keeps local coordinates equal to world ones for
    // z-up scenes, so a user-given `aabb` reads naturally.
    let frame = GroundFrame::from_up(DVec3::ZERO, up);
    let local_means: Vec<DVec3> = means.iter().map(|&p| frame.to_local(p)).collect();
    let local_centres: Vec<DVec3> = centres.iter().map(|&p| frame.to_local(p)).collect();
    let contraction = match params.aabb {
        Some((lo, hi)) => {
            if (0..3).any(|a| hi[a] <= lo[a]) {
                return Err(format!(
                    "aabb min {lo:?} must be below max {hi:?} on every axis"
                ));
            }
            Contraction::new(DVec3::from_array(lo), DVec3::from_array(hi))
        }
        None => Contraction::from_cameras(&local_centres, &local_means),
    }
    // A ground-plane grid contracts in the ground plane (see `contraction`).
    .over_axes(params.block_dim.len().clamp(2, 3));
    let contracted_gaussians: Vec<DVec3> = local_means
        .iter()
        .map(|&p| contraction.contract(p))
        .collect();
    let contracted_cameras: Vec<DVec3> = local_centres
        .iter()
        .map(|&p| contraction.contract(p))
        .collect();
    let grid = BlockGrid::new(&params.block_dim, params.edge_rule, &contracted_gaussians)?;
    let members = assign_gaussians(&grid, &contracted_gaussians, params.delta_share);
    let ssim = if params.visibility && grid.num_blocks() > 1 {
        let geo: Vec<usize> = contracted_cameras
            .iter()
            .map(|&c| grid.block_of(c))
            .collect();
        Some(ssim_without_blocks(
            gaussians,
            cameras,
            &members,
            |j, v| geo[v] == j,
            render,
            progress,
        )?)
    } else {
        None
    };
    let views = assign_views(&grid, &contracted_cameras, ssim.as_deref(), params.epsilon);
    let refine = views
        .iter()
        .map(|v| v.len() >= params.min_views.max(1))
        .collect();
    Ok(PlanResult {
        layout: Layout {
            frame,
            contraction,
            grid,
        },
        members,
        views,
        refine,
        contracted_gaussians,
        contracted_cameras,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Intrinsics, Pose};
    use crate::gaussians::{SH_C0, logit};
    use glam::DMat3;

    /// A nadir camera at `(x, y, 10)` looking down −z (world z is up).
    fn nadir(x: f64, y: f64) -> Camera {
        nadir_at(x, y, 10.0)
    }

    fn nadir_at(x: f64, y: f64, z: f64) -> Camera {
        // Camera axes in world: x right = +X, y down = −Y, z forward = −Z.
        let r = DMat3::from_cols(DVec3::X, -DVec3::Y, -DVec3::Z).transpose();
        let c = DVec3::new(x, y, z);
        Camera {
            intrinsics: Intrinsics {
                width: 32,
                height: 32,
                fx: 20.0,
                fy: 20.0,
                cx: 16.0,
                cy: 16.0,
            },
            pose: Pose::from_rotation_translation(r, -(r * c)),
        }
    }

    fn ground_grid() -> Gaussians {
        let mut g = Gaussians::empty(0);
        let dc = (0.8 - 0.5) / SH_C0;
        for i in 0..20 {
            for j in 0..20 {
                let (x, y) = (i as f32 - 9.5, j as f32 - 9.5);
                g.push(
                    [x, y, 0.0],
                    [(-0.2f32); 3],
                    [1.0, 0.0, 0.0, 0.0],
                    logit(0.8),
                    &[dc, dc * (i as f32 / 20.0), 0.0],
                );
            }
        }
        g
    }

    fn params(visibility: bool) -> PlanParams {
        PlanParams {
            block_dim: vec![2, 2],
            edge_rule: EdgeRule::Uniform,
            delta_share: 0.05,
            epsilon: 0.08,
            visibility,
            min_views: 1,
            aabb: None,
        }
    }

    /// Nadir cameras over the centres of the four quadrants.
    fn quadrant_cameras() -> Vec<Camera> {
        [(-5.0, -5.0), (5.0, -5.0), (-5.0, 5.0), (5.0, 5.0)]
            .iter()
            .map(|&(x, y)| nadir(x, y))
            .collect()
    }

    fn run(g: &Gaussians, cams: &[Camera], p: &PlanParams) -> Result<PlanResult, String> {
        plan(g, cams, DVec3::Z, p, &RenderOptions::default(), |_, _| {})
    }

    /// How many blocks train with view `v`.
    fn blocks_holding(r: &PlanResult, v: usize) -> usize {
        r.views
            .iter()
            .filter(|b| b.iter().any(|(i, _)| *i == v))
            .count()
    }

    #[test]
    fn four_cameras_over_four_quadrants() {
        let g = ground_grid();
        let cams = quadrant_cameras();
        let r = run(&g, &cams, &params(false)).unwrap();
        let owned: usize = r.members.iter().map(|m| m.owned.len()).sum();
        assert_eq!(owned, g.len());
        for v in &r.views {
            assert_eq!(v.len(), 1, "each block gets exactly its own camera: {v:?}");
        }
        // Owners agree with the layout's world-point rule.
        for (j, m) in r.members.iter().enumerate() {
            for &i in &m.owned {
                let p = DVec3::from_array(g.mean(i as usize).map(f64::from));
                assert_eq!(r.layout.block_of(p), j);
            }
        }
    }

    #[test]
    fn a_flight_layer_far_above_the_ground_still_spreads_a_3x3_grid() {
        // Survey cameras in a layer 0.4 m thick, 10 m above the ground: the
        // default box is 0.4 m high on the cameras alone. The uniform 3×3
        // edges sit at ±2 m, so the centre block holds the 4 × 4 Gaussians
        // within them and every block owns some.
        let g = ground_grid();
        let cams: Vec<Camera> = (0..9)
            .map(|k| {
                let (x, y) = ((k % 3) as f64 * 6.0 - 6.0, (k / 3) as f64 * 6.0 - 6.0);
                nadir_at(x, y, if k % 2 == 0 { 9.8 } else { 10.2 })
            })
            .collect();
        let mut p = params(false);
        p.block_dim = vec![3, 3];
        let r = run(&g, &cams, &p).unwrap();
        let owned: Vec<usize> = r.members.iter().map(|m| m.owned.len()).collect();
        assert_eq!(owned[4], 16, "centre block: {owned:?}");
        assert!(owned.iter().all(|&n| n > 0), "{owned:?}");
        assert!(r.layout.contraction.aabb_min[2] <= 0.0);
    }

    #[test]
    fn a_view_over_a_boundary_is_shared_by_visibility() {
        let g = ground_grid();
        // Cameras at the four quadrant centres plus one over the centre,
        // which sees all four blocks.
        let mut cams = quadrant_cameras();
        cams.push(nadir(0.1, 0.1));
        let r = run(&g, &cams, &params(true)).unwrap();
        let holders = blocks_holding(&r, 4);
        assert_eq!(
            holders, 4,
            "the central view matters to every block: {:?}",
            r.views
        );
        let geo_only = run(&g, &cams, &params(false)).unwrap();
        let holders = blocks_holding(&geo_only, 4);
        assert_eq!(holders, 1);
    }

    #[test]
    fn min_views_marks_blocks_not_refined() {
        let g = ground_grid();
        let cams = vec![nadir(-5.0, -5.0), nadir(-4.0, -5.0), nadir(5.0, 5.0)];
        let mut p = params(false);
        p.min_views = 2;
        p.aabb = Some(([-10.0, -10.0, -1.0], [10.0, 10.0, 1.0]));
        let r = run(&g, &cams, &p).unwrap();
        assert_eq!(r.refine.iter().filter(|&&x| x).count(), 1);
    }

    #[test]
    fn bad_aabb_is_refused() {
        let mut p = params(false);
        p.aabb = Some(([0.0; 3], [1.0, -1.0, 1.0]));
        let e = run(&ground_grid(), &[nadir(0.0, 0.0)], &p).unwrap_err();
        assert!(e.contains("aabb"), "{e}");
    }
}
