//! The `partition` artifact: how the coarse model is split into blocks.
//!
//! `plan.json` holds the geometry (ground frame, contraction, grid), the
//! parameters, and per block its bounds, counts and views with the reason
//! each view was assigned; the Gaussian index sets, which can hold millions
//! of entries, are raw little-endian `u32` files under `blocks/`. The
//! manifest's `blocks` list names the blocks to refine (the runner fans the
//! trainer out over it).

use std::fs;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use urbangs_engine::gaussians::Gaussians;
use urbangs_engine::partition::{BlockMembers, Layout, ViewReason};

use crate::manifest::{Manifest, ManifestError};

pub const KIND: &str = "partition";
pub const SCHEMA_VERSION: u32 = 1;
pub const PLAN_FILE: &str = "plan.json";
pub const PICTURE_FILE: &str = "partition.png";

#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    #[error(transparent)]
    Manifest(#[from] ManifestError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: invalid partition plan: {msg}")]
    Invalid { path: PathBuf, msg: String },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> PlanError + '_ {
    move |source| PlanError::Io {
        path: path.to_owned(),
        source,
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlannedView {
    pub name: String,
    pub reason: ViewReason,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlannedBlock {
    pub index: usize,
    pub coords: Vec<usize>,
    /// Per grid axis `(min, max)` in contracted space (±1e300 = open side).
    pub bounds_contracted: Vec<(f64, f64)>,
    /// The same bounds in the local ground frame (metres; ±∞ serialised as
    /// ±1e300).
    pub bounds_local: Vec<(f64, f64)>,
    pub num_owned: usize,
    pub num_shared: usize,
    pub views: Vec<PlannedView>,
    /// False when the block had fewer views than `min_views`: it is not
    /// refined and the merge keeps its coarse Gaussians.
    pub refine: bool,
}

/// A refine run's share of the model ([`Plan::block_training`]).
#[derive(Clone, Debug, PartialEq)]
pub struct BlockTraining {
    /// Names of the block's training views.
    pub views: Vec<String>,
    /// Per Gaussian of the starting model: not trained in this block.
    pub frozen: Vec<bool>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    pub layout: Layout,
    pub delta_share: f64,
    pub epsilon: f64,
    pub min_views: usize,
    pub num_gaussians: usize,
    pub blocks: Vec<PlannedBlock>,
}

fn owned_path(dir: &Path, j: usize) -> PathBuf {
    dir.join(format!("blocks/{j:03}/owned.u32"))
}

fn shared_path(dir: &Path, j: usize) -> PathBuf {
    dir.join(format!("blocks/{j:03}/shared.u32"))
}

fn write_u32s(path: &Path, v: &[u32]) -> Result<(), PlanError> {
    if let Some(parent) = path.parent() {
        fs::create_dir_all(parent).map_err(io(parent))?;
    }
    let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    fs::write(path, bytes).map_err(io(path))
}

fn read_u32s(path: &Path, limit: usize) -> Result<Vec<u32>, PlanError> {
    let bytes = fs::read(path).map_err(io(path))?;
    if bytes.len() % 4 != 0 {
        return Err(PlanError::Invalid {
            path: path.to_owned(),
            msg: format!("{} bytes is not a whole number of u32 indices", bytes.len()),
        });
    }
    let v: Vec<u32> = bytes
        .chunks_exact(4)
        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    if let Some(bad) = v.iter().find(|&&i| i as usize >= limit) {
        return Err(PlanError::Invalid {
            path: path.to_owned(),
            msg: format!("index {bad} is out of range for {limit} Gaussians"),
        });
    }
    Ok(v)
}

impl Plan {
    /// Writes `plan.json` and the index files into an artifact directory.
    pub fn write(&self, dir: &Path, members: &[BlockMembers]) -> Result<(), PlanError> {
        assert_eq!(members.len(), self.blocks.len(), "one member set per block");
        for (j, m) in members.iter().enumerate() {
            write_u32s(&owned_path(dir, j), &m.owned)?;
            write_u32s(&shared_path(dir, j), &m.shared)?;
        }
        let path = dir.join(PLAN_FILE);
        let text = serde_json::to_string_pretty(self).expect("plan serialises");
        fs::write(&path, text).map_err(io(&path))
    }

    /// Reads a published partition artifact (kind and schema checked).
    pub fn read(dir: &Path) -> Result<Plan, PlanError> {
        Manifest::read_expecting(dir, KIND, SCHEMA_VERSION)?;
        Plan::read_file(&dir.join(PLAN_FILE))
    }

    fn read_file(path: &Path) -> Result<Plan, PlanError> {
        let text = fs::read_to_string(path).map_err(io(path))?;
        let plan: Plan = serde_json::from_str(&text).map_err(|e| PlanError::Invalid {
            path: path.to_owned(),
            msg: e.to_string(),
        })?;
        if plan.blocks.len() != plan.layout.grid.num_blocks() {
            return Err(PlanError::Invalid {
                path: path.to_owned(),
                msg: format!(
                    "{} blocks listed for a grid of {}",
                    plan.blocks.len(),
                    plan.layout.grid.num_blocks()
                ),
            });
        }
        Ok(plan)
    }

    /// The owned and shared Gaussian indices of block `j`.
    pub fn members(&self, dir: &Path, j: usize) -> Result<BlockMembers, PlanError> {
        Ok(BlockMembers {
            owned: read_u32s(&owned_path(dir, j), self.num_gaussians)?,
            shared: read_u32s(&shared_path(dir, j), self.num_gaussians)?,
        })
    }

    /// What a refine run of block `j` trains, for a model of `model_len`
    /// Gaussians: the block's views, and which Gaussians stay frozen (all
    /// but the block's owned and shared ones).
    pub fn block_training(
        &self,
        dir: &Path,
        j: usize,
        model_len: usize,
    ) -> Result<BlockTraining, PlanError> {
        let plan_file = || dir.join(PLAN_FILE);
        let Some(block) = self.blocks.get(j) else {
            return Err(PlanError::Invalid {
                path: plan_file(),
                msg: format!(
                    "block {j} is not in the plan ({} blocks)",
                    self.blocks.len()
                ),
            });
        };
        let members = self.members(dir, j)?;
        let mut frozen = vec![true; model_len];
        for i in members.all() {
            let Some(f) = frozen.get_mut(i as usize) else {
                return Err(PlanError::Invalid {
                    path: plan_file(),
                    msg: format!(
                        "block {j} names Gaussian {i}, beyond the model's {model_len} (plan and model disagree)"
                    ),
                });
            };
            *f = false;
        }
        Ok(BlockTraining {
            views: block.views.iter().map(|v| v.name.clone()).collect(),
            frozen,
        })
    }

    /// The Gaussians a refine run of block `j` publishes: trained ones
    /// (`frozen[i]` false) whose centre lies in the block, so the merge
    /// gets every region from exactly one block.
    pub fn owned_after_refine(&self, j: usize, model: &Gaussians, frozen: &[bool]) -> Vec<usize> {
        (0..model.len())
            .filter(|&i| {
                !frozen[i]
                    && self
                        .layout
                        .block_of(glam::Vec3::from_array(model.mean(i)).as_dvec3())
                        == j
            })
            .collect()
    }

    /// Indices of the blocks that are refined, in block order (the order
    /// of the fan-out and of the refined models).
    pub fn refined_blocks(&self) -> Vec<usize> {
        self.blocks
            .iter()
            .filter(|b| b.refine)
            .map(|b| b.index)
            .collect()
    }

    /// The fan-out list for the manifest: one entry per block to refine.
    pub fn refine_list(&self) -> Vec<serde_json::Value> {
        self.blocks
            .iter()
            .filter(|b| b.refine)
            .map(|b| {
                serde_json::json!({
                    "block": b.index,
                    "coords": b.coords,
                    "gaussians": b.num_owned + b.num_shared,
                    "views": b.views.len(),
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;
    use urbangs_engine::partition::{
        BlockGrid, Contraction, EdgeRule, GroundFrame, assign_gaussians,
    };

    #[test]
    fn plan_round_trips_with_members() {
        let dir = tempfile::tempdir().unwrap();
        let grid = BlockGrid::new(&[2, 1], EdgeRule::Uniform, &[]).unwrap();
        let pts = vec![DVec3::new(-0.5, 0.0, 0.0), DVec3::new(0.01, 0.0, 0.0)];
        let members = assign_gaussians(&grid, &pts, 0.05);
        let blocks = (0..2)
            .map(|j| PlannedBlock {
                index: j,
                coords: grid.coords(j),
                bounds_contracted: grid.bounds(j),
                bounds_local: grid.bounds(j),
                num_owned: members[j].owned.len(),
                num_shared: members[j].shared.len(),
                views: vec![PlannedView {
                    name: format!("v{j}.png"),
                    reason: ViewReason::Geometric,
                }],
                refine: j == 0,
            })
            .collect();
        let plan = Plan {
            layout: Layout {
                frame: GroundFrame::from_up(DVec3::ZERO, DVec3::Z),
                contraction: Contraction::new(DVec3::splat(-1.0), DVec3::ONE),
                grid,
            },
            delta_share: 0.05,
            epsilon: 0.08,
            min_views: 1,
            num_gaussians: 2,
            blocks,
        };
        plan.write(dir.path(), &members).unwrap();
        let back = Plan::read_file(&dir.path().join(PLAN_FILE)).unwrap();
        assert_eq!(back, plan);
        assert_eq!(back.members(dir.path(), 0).unwrap(), members[0]);
        assert_eq!(back.refine_list().len(), 1);
    }

    #[test]
    fn corrupt_index_files_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.u32");
        fs::write(&p, [1u8, 2, 3]).unwrap();
        let e = read_u32s(&p, 10).unwrap_err().to_string();
        assert!(e.contains("x.u32") && e.contains("whole number"), "{e}");
        fs::write(&p, 99u32.to_le_bytes()).unwrap();
        let e = read_u32s(&p, 10).unwrap_err().to_string();
        assert!(e.contains("out of range"), "{e}");
    }
}
