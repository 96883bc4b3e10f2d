//! `urbangs-partition`: the (pruned) coarse model and the scene's training
//! views → the partition plan, with its top-down picture. The planning is
//! `urbangs_engine::partition::planner`; this binary maps parameters and files.

use std::process::ExitCode;

use anyhow::{Context, bail};
use glam::DVec3;
use serde::{Deserialize, Serialize};
use urbangs_artifacts::model::{read_model, require_gaussians};
use urbangs_artifacts::partition_plan::{self, Plan, PlannedBlock, PlannedView};
use urbangs_artifacts::scene::{Scene, Split};
use urbangs_engine::partition::{EdgeRule, PlanParams, picture, plan as plan_partition};
use urbangs_engine::raster::RenderOptions;
use urbangs_stages::{InputDecl, Stage, StageContext, stage_main};

#[derive(clap::Args, Serialize, Deserialize, Clone, Debug)]
struct PartitionParams {
    /// Blocks per axis in contracted space: bx,by (ground plane) or bx,by,bz
    #[arg(long, value_delimiter = ',', default_values_t = [2usize, 2])]
    block_dim: Vec<usize>,
    /// Interior block edges: uniform (CityGaussian V1) or quantile (balanced counts, after V2)
    #[arg(long, default_value = "uniform")]
    edge_rule: String,
    /// Boundary sharing distance in contracted units (the foreground box spans 2)
    #[arg(long, default_value_t = 0.05)]
    delta_share: f64,
    /// B_vis: a view trains a block when removing the block drops its SSIM below 1 − epsilon
    #[arg(long, default_value_t = 0.08)]
    epsilon: f64,
    /// Use the visibility criterion B_vis (renders); off = geometric B_geo only
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    visibility: bool,
    /// Blocks with fewer views are not refined; the merge keeps their coarse Gaussians
    #[arg(long, default_value_t = 3)]
    min_views: usize,
    /// Foreground box in the ground frame: minx,miny,minz,maxx,maxy,maxz (default: from the cameras)
    #[arg(long, value_delimiter = ',', num_args = 6)]
    aabb: Option<Vec<f64>>,
    /// Side of the top-down picture in pixels
    #[arg(long, default_value_t = 800)]
    picture_size: usize,
}

/// Upper bound on the block count: far more than a GPU cluster refines at
/// once, and each block writes its own artifact.
const MAX_BLOCKS: usize = 4096;

/// The engine's plan parameters, or why these stage params are unusable.
fn plan_params(p: &PartitionParams) -> anyhow::Result<PlanParams> {
    if !(2..=3).contains(&p.block_dim.len()) || p.block_dim.contains(&0) {
        bail!(
            "block_dim {:?}: give 2 (ground grid) or 3 counts, each at least 1",
            p.block_dim
        );
    }
    let blocks = p
        .block_dim
        .iter()
        .try_fold(1usize, |a, &b| a.checked_mul(b));
    if blocks.is_none_or(|b| b > MAX_BLOCKS) {
        bail!(
            "block_dim {:?} asks for more than {MAX_BLOCKS} blocks",
            p.block_dim
        );
    }
    let edge_rule = match p.edge_rule.as_str() {
        "uniform" => EdgeRule::Uniform,
        "quantile" => EdgeRule::Quantile,
        other => bail!("edge_rule '{other}' is unknown; use uniform or quantile"),
    };
    let aabb = match &p.aabb {
        None => None,
        Some(v) if v.len() == 6 => Some(([v[0], v[1], v[2]], [v[3], v[4], v[5]])),
        Some(v) => bail!("aabb needs 6 numbers (min xyz, max xyz), got {}", v.len()),
    };
    Ok(PlanParams {
        block_dim: p.block_dim.clone(),
        edge_rule,
        delta_share: p.delta_share,
        epsilon: p.epsilon,
        visibility: p.visibility,
        min_views: p.min_views,
        aabb,
    })
}

struct Partition;

impl Stage for Partition {
    const NAME: &'static str = "partition";
    const ABOUT: &'static str = "Partition the coarse model into blocks (contraction, boundary sharing, geometric-or-visual view assignment) and draw the layout";
    const INPUTS: &'static [InputDecl] = &[
        InputDecl {
            name: "scene",
            help: "Scene artifact (training views, up axis)",
            required: true,
        },
        InputDecl {
            name: "model",
            help: "Model artifact to partition (the SAGP-pruned coarse model)",
            required: true,
        },
    ];
    const OUTPUT_KIND: &'static str = partition_plan::KIND;
    const OUTPUT_SCHEMA: u32 = partition_plan::SCHEMA_VERSION;
    type Params = PartitionParams;

    fn validate(p: &PartitionParams) -> anyhow::Result<()> {
        plan_params(p).map(drop)
    }

    fn run(ctx: &mut StageContext, p: &PartitionParams) -> anyhow::Result<()> {
        let params = plan_params(p)?;
        let scene = Scene::read(ctx.input("scene")?)?;
        let (gaussians, _) = read_model(ctx.input("model")?)?;
        require_gaussians(&gaussians, ctx.input("model")?)?;
        let train = scene.split_indices(Split::Train);
        let cameras: Vec<_> = train.iter().map(|&v| scene.views()[v].camera).collect();
        let blocks: usize = p.block_dim.iter().product();
        if blocks > gaussians.len() || blocks > cameras.len() {
            bail!(
                "block_dim {:?} asks for {blocks} blocks, but the model has {} Gaussians and the scene {} training views; \
                 a block needs Gaussians and views of its own, use at most {} blocks",
                p.block_dim,
                gaussians.len(),
                cameras.len(),
                gaussians.len().min(cameras.len())
            );
        }
        let up = DVec3::from_array(scene.info.up);
        ctx.events.info(format!(
            "partitioning {} Gaussians into {:?} blocks over {} training views",
            gaussians.len(),
            p.block_dim,
            cameras.len()
        ));
        let events = &ctx.events;
        let result = plan_partition(
            &gaussians,
            &cameras,
            up,
            &params,
            &RenderOptions::default(),
            |done, total| events.progress(done as u64, total as u64, "B_vis renders", &[]),
        )
        .map_err(anyhow::Error::msg)
        .context("planning the partition")?;

        let blocks: Vec<PlannedBlock> = (0..result.layout.grid.num_blocks())
            .map(|j| PlannedBlock {
                index: j,
                coords: result.layout.grid.coords(j),
                bounds_contracted: result.layout.grid.bounds(j),
                bounds_local: result.layout.local_bounds(j),
                num_owned: result.members[j].owned.len(),
                num_shared: result.members[j].shared.len(),
                views: result.views[j]
                    .iter()
                    .map(|&(v, reason)| PlannedView {
                        name: scene.views()[train[v]].name.clone(),
                        reason,
                    })
                    .collect(),
                refine: result.refine[j],
            })
            .collect();
        for b in &blocks {
            let state = if b.refine {
                "refined".to_string()
            } else {
                format!(
                    "NOT refined (fewer than {} views; keeps its coarse Gaussians)",
                    p.min_views
                )
            };
            ctx.events.info(format!(
                "block {} {:?}: {} owned + {} shared Gaussians, {} views, {state}",
                b.index,
                b.coords,
                b.num_owned,
                b.num_shared,
                b.views.len()
            ));
        }
        let plan = Plan {
            layout: result.layout.clone(),
            delta_share: p.delta_share,
            epsilon: p.epsilon,
            min_views: p.min_views,
            num_gaussians: gaussians.len(),
            blocks,
        };
        plan.write(ctx.out_dir(), &result.members)?;
        ctx.lists.insert("blocks".into(), plan.refine_list());

        let owner: Vec<usize> = result
            .contracted_gaussians
            .iter()
            .map(|&x| result.layout.grid.block_of(x))
            .collect();
        let pic = picture::draw(
            &result.layout.grid,
            &result.contracted_gaussians,
            &owner,
            &result.contracted_cameras,
            p.picture_size,
        );
        let path = ctx.out_dir().join(partition_plan::PICTURE_FILE);
        image::RgbImage::from_raw(pic.size as u32, pic.size as u32, pic.rgb)
            .expect("picture buffer matches its size")
            .save(&path)
            .with_context(|| format!("writing {}", path.display()))?;
        Ok(())
    }
}

fn main() -> ExitCode {
    stage_main::<Partition>()
}
