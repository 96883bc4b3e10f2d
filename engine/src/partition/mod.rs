//! Partitioning a coarse model into blocks for parallel refinement
//! (UrbanGS section 3.4 and appendix C, after CityGaussian).
//!
//! The steps, one module each:
//! * [`frame`]: a ground-aligned frame (the scene's up axis is not z in
//!   COLMAP's arbitrary world frame);
//! * [`contraction`]: the CityGaussian contraction that maps the foreground
//!   box linearly to `[-1, 1]` and squashes the unbounded rest into `(1, 2)`;
//! * [`grid`]: block edges in contracted space (uniform or quantile-based),
//!   half-open cells, distances to cells;
//! * [`assign`]: which Gaussians each block owns or shares, and which views
//!   each block trains with (`B_geo ∨ B_vis`);
//! * [`layout`]: frame + contraction + grid: "which block is this world
//!   point in";
//! * [`visibility`]: the SSIM-with-a-block-removed measurements for `B_vis`;
//! * [`planner`]: all of the above for one model and set of views;
//! * [`merge`]: per-block models back into one, by ownership;
//! * [`picture`]: the top-down picture of blocks, Gaussians and cameras;
//! * [`seams`]: PSNR along projected block boundaries vs away from them.
//!
//! Membership and the geometric criterion work on plain positions; only
//! the visibility criterion renders (with the CPU rasteriser).

pub mod assign;
pub mod contraction;
pub mod frame;
pub mod grid;
pub mod layout;
pub mod merge;
pub mod picture;
pub mod planner;
pub mod seams;
pub mod visibility;

pub use assign::{BlockMembers, ViewReason, assign_gaussians, assign_views};
pub use contraction::Contraction;
pub use frame::GroundFrame;
pub use grid::{BlockGrid, EdgeRule};
pub use layout::Layout;
pub use merge::{BlockSource, MergedBlock, merge_blocks};
pub use planner::{PlanParams, PlanResult, plan};

/// Two blocks split at world x = 0 (the foreground box ±10 is symmetric,
/// z up): the layout the merge and seam tests share.
#[cfg(test)]
pub(crate) fn two_block_test_layout() -> Layout {
    Layout {
        frame: GroundFrame::from_up(glam::DVec3::ZERO, glam::DVec3::Z),
        contraction: Contraction::new(glam::DVec3::splat(-10.0), glam::DVec3::splat(10.0)),
        grid: BlockGrid::new(&[2, 1], EdgeRule::Uniform, &[]).unwrap(),
    }
}
