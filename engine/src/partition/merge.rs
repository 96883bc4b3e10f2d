//! Merging refined blocks back into one model.
//!
//! Every block contributes exactly the Gaussians whose (refined) mean lies
//! in its own half-open cell — the same [`Layout::block_of`] rule that
//! decided ownership before training — so shared boundary copies are kept
//! once, by the block that owns their final position. Blocks that were not
//! refined contribute their coarse Gaussians by the same rule.

use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::Layout;
use crate::gaussians::Gaussians;

/// Where a block's Gaussians come from in a merge.
pub enum BlockSource<'a> {
    Refined(&'a Gaussians),
    Coarse,
}

#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct MergedBlock {
    pub block: usize,
    pub refined: bool,
    /// Gaussians the block's model held.
    pub input: usize,
    /// Of those, the ones it owns and contributes.
    pub kept: usize,
}

/// Indices of `g`'s Gaussians whose mean lies in block `j`.
pub fn owned_indices(layout: &Layout, g: &Gaussians, j: usize) -> Vec<usize> {
    (0..g.len())
        .filter(|&i| layout.block_of(DVec3::from_array(g.mean(i).map(f64::from))) == j)
        .collect()
}

/// Merges per-block models (`sources[j]` for block `j`) with the coarse
/// model filling in blocks that were not refined.
pub fn merge_blocks(
    layout: &Layout,
    coarse: &Gaussians,
    sources: &[BlockSource],
) -> Result<(Gaussians, Vec<MergedBlock>), String> {
    if sources.len() != layout.grid.num_blocks() {
        return Err(format!(
            "{} block sources for a grid of {} blocks",
            sources.len(),
            layout.grid.num_blocks()
        ));
    }
    let degree = sources
        .iter()
        .find_map(|s| match s {
            BlockSource::Refined(g) => Some(g.sh_degree),
            BlockSource::Coarse => None,
        })
        .unwrap_or(coarse.sh_degree);
    let mut merged = Gaussians::empty(degree);
    let mut report = Vec::with_capacity(sources.len());
    for (j, source) in sources.iter().enumerate() {
        let (g, refined) = match source {
            BlockSource::Refined(g) => (*g, true),
            BlockSource::Coarse => (coarse, false),
        };
        if g.sh_degree != degree {
            return Err(format!(
                "block {j} has SH degree {}, the other blocks {degree}; refine all blocks with the same settings",
                g.sh_degree
            ));
        }
        let keep = owned_indices(layout, g, j);
        merged.extend(&g.select(&keep));
        report.push(MergedBlock {
            block: j,
            refined,
            input: g.len(),
            kept: keep.len(),
        });
    }
    Ok((merged, report))
}

#[cfg(test)]
mod tests {
    use super::super::two_block_test_layout as layout;
    use super::*;

    fn at(xs: &[f32]) -> Gaussians {
        let mut g = Gaussians::empty(0);
        for &x in xs {
            g.push(
                [x, 0.0, 0.0],
                [0.0; 3],
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                &[x, 0.0, 0.0],
            );
        }
        g
    }

    #[test]
    fn shared_copies_are_kept_once_by_their_owner() {
        // Both blocks trained the boundary Gaussian at x = 0.1 (owned by
        // block 1) and the one at −0.1 (owned by block 0).
        let left = at(&[-5.0, -0.1, 0.1]);
        let right = at(&[-0.1, 0.1, 5.0]);
        let (m, report) = merge_blocks(
            &layout(),
            &at(&[]),
            &[BlockSource::Refined(&left), BlockSource::Refined(&right)],
        )
        .unwrap();
        assert_eq!(m.len(), 4);
        let xs: Vec<f32> = (0..m.len()).map(|i| m.mean(i)[0]).collect();
        assert_eq!(xs, vec![-5.0, -0.1, 0.1, 5.0]);
        assert_eq!(report[0].kept, 2);
        assert_eq!(report[1].input, 3);
    }

    #[test]
    fn unrefined_blocks_keep_coarse_gaussians() {
        let coarse = at(&[-3.0, 3.0, 4.0]);
        let right = at(&[2.0]);
        let (m, report) = merge_blocks(
            &layout(),
            &coarse,
            &[BlockSource::Coarse, BlockSource::Refined(&right)],
        )
        .unwrap();
        let xs: Vec<f32> = (0..m.len()).map(|i| m.mean(i)[0]).collect();
        assert_eq!(xs, vec![-3.0, 2.0]);
        assert!(!report[0].refined && report[1].refined);
    }

    #[test]
    fn mismatched_inputs_are_refused() {
        let e = merge_blocks(&layout(), &at(&[]), &[BlockSource::Coarse]).unwrap_err();
        assert!(e.contains("2 blocks"), "{e}");
    }
}
