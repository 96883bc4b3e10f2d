//! `urbangs-merge`: the refined blocks (one model artifact each, in the
//! order of the plan's `blocks` list) → one model. Ownership is decided by
//! `urbangs_engine::partition::merge_blocks`.

use std::process::ExitCode;

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use urbangs_artifacts::model::{self, read_model, write_model};
use urbangs_artifacts::partition_plan::Plan;
use urbangs_engine::gaussians::Gaussians;
use urbangs_engine::partition::{BlockSource, merge_blocks};
use urbangs_stages::{InputDecl, Stage, StageContext, stage_main};

#[derive(clap::Args, Serialize, Deserialize, Clone, Debug)]
struct MergeParams {}

struct Merge;

impl Stage for Merge {
    const NAME: &'static str = "merge";
    const ABOUT: &'static str =
        "Merge refined blocks into one model: each block keeps the Gaussians it owns";
    const INPUTS: &'static [InputDecl] = &[
        InputDecl {
            name: "plan",
            help: "Partition artifact",
            required: true,
        },
        InputDecl {
            name: "coarse",
            help: "The model that was partitioned (fills blocks that were not refined)",
            required: true,
        },
        InputDecl {
            name: "blocks",
            help: "Refined block models, in the order of the plan's blocks list",
            required: false,
        },
    ];
    const OUTPUT_KIND: &'static str = model::KIND;
    const OUTPUT_SCHEMA: u32 = model::SCHEMA_VERSION;
    type Params = MergeParams;

    fn run(ctx: &mut StageContext, _: &MergeParams) -> anyhow::Result<()> {
        let plan_dir = ctx.input("plan")?;
        let plan = Plan::read(plan_dir)?;
        let (coarse, _) = read_model(ctx.input("coarse")?)?;
        let block_dirs = if ctx.has_input("blocks") {
            ctx.input_list("blocks")?
        } else {
            Vec::new()
        };
        let refined = plan.refined_blocks();
        if block_dirs.len() != refined.len() {
            bail!(
                "the plan refines {} blocks ({refined:?}) but {} block models were given",
                refined.len(),
                block_dirs.len()
            );
        }
        let mut models: Vec<Option<Gaussians>> = vec![None; plan.blocks.len()];
        for (&j, dir) in refined.iter().zip(&block_dirs) {
            let (g, _) = read_model(dir).with_context(|| format!("block {j}"))?;
            models[j] = Some(g);
        }
        let sources: Vec<BlockSource> = models
            .iter()
            .map(|m| m.as_ref().map_or(BlockSource::Coarse, BlockSource::Refined))
            .collect();
        let (merged, report) =
            merge_blocks(&plan.layout, &coarse, &sources).map_err(anyhow::Error::msg)?;
        for b in &report {
            ctx.events.info(format!(
                "block {}: kept {} of {} Gaussians ({})",
                b.block,
                b.kept,
                b.input,
                if b.refined { "refined" } else { "coarse" }
            ));
        }
        ctx.events
            .info(format!("merged model: {} Gaussians", merged.len()));
        let info = serde_json::json!({ "merged_from": report, "num_gaussians": merged.len() });
        write_model(ctx.out_dir(), &merged, info.clone())?;
        let path = ctx.out_dir().join("merge.json");
        std::fs::write(&path, serde_json::to_string_pretty(&info)?)
            .with_context(|| format!("writing {}", path.display()))?;
        Ok(())
    }
}

fn main() -> ExitCode {
    stage_main::<Merge>()
}
