//! `urbangs-synth`: generates the synthetic city dataset (Mill-19 layout)
//! with exact ground truth and simulated priors. The engine
//! (`urbangs_engine::synth`) computes everything and
//! `urbangs_artifacts::synth_dataset` (which documents the layout) writes
//! it; this binary maps the parameters and reports progress.

use std::process::ExitCode;

use anyhow::anyhow;
use glam::DVec3;
use serde::{Deserialize, Serialize};
use urbangs_artifacts::synth_dataset::{
    self, colmap_model, create_dirs, write_colmap, write_ground_truth, write_previews,
    write_scene_json, write_view,
};
use urbangs_engine::synth::priors::PriorParams;
use urbangs_engine::synth::{Preset, Split, Synth, SynthConfig, ViewKind};
use urbangs_stages::{InputDecl, Stage, StageContext, stage_main};

#[derive(clap::Args, Serialize, Deserialize, Clone, Debug)]
struct SynthParams {
    /// City size and rendering preset: tiny (tests), small (default pipeline), city (benchmarks)
    #[arg(long, default_value = "small")]
    preset: String,
    /// Seed of everything random: same seed, byte-identical dataset
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Also write the COLMAP models as .txt next to the .bin files
    #[arg(long, default_value_t = false)]
    text: bool,
    /// Set every monocular-prior degradation to zero (debugging the prior alignment)
    #[arg(long, default_value_t = false)]
    ideal_priors: bool,
    /// Spacing of the dense ground-truth point cloud in metres (default: the preset's)
    #[arg(long)]
    gt_spacing: Option<f64>,
}

struct SynthStage;

impl Stage for SynthStage {
    const NAME: &'static str = "synth";
    const ABOUT: &'static str =
        "Generate the synthetic city dataset (images, COLMAP models, exact GT, simulated priors)";
    const INPUTS: &'static [InputDecl] = &[];
    const OUTPUT_KIND: &'static str = synth_dataset::KIND;
    const OUTPUT_SCHEMA: u32 = synth_dataset::SCHEMA_VERSION;
    type Params = SynthParams;

    fn run(ctx: &mut StageContext, params: &SynthParams) -> anyhow::Result<()> {
        let config = config(params)?;
        let pool = ctx.thread_pool()?;
        pool.install(|| generate(ctx, config, params))
    }
}

fn config(params: &SynthParams) -> anyhow::Result<SynthConfig> {
    let preset = Preset::from_name(&params.preset).ok_or_else(|| {
        let names: Vec<_> = Preset::ALL.iter().map(|p| p.name()).collect();
        anyhow!(
            "unknown preset '{}'; choose one of: {}",
            params.preset,
            names.join(", ")
        )
    })?;
    let mut config = SynthConfig::preset(preset);
    if params.ideal_priors {
        config.priors = PriorParams::ideal();
    }
    if let Some(s) = params.gt_spacing {
        if !(s.is_finite() && s >= 0.05) {
            anyhow::bail!("--gt-spacing {s}: must be a spacing in metres of at least 0.05");
        }
        config.gt.point_spacing = s;
    }
    Ok(config)
}

fn generate(ctx: &StageContext, config: SynthConfig, params: &SynthParams) -> anyhow::Result<()> {
    let out = ctx.out_dir().to_path_buf();
    create_dirs(&out)?;
    let synth = Synth::new(config, params.seed);
    ctx.events.info(format!(
        "city of {} primitives, {} views ({} train)",
        synth.scene.shapes.len(),
        synth.views.len(),
        synth.split(Split::Train).len()
    ));
    let sfm = synth.sfm();
    ctx.events
        .info(format!("simulated SfM: {} points", sfm.points.len()));

    let preview = synth
        .views
        .iter()
        .position(|v| v.kind == ViewKind::Orbit)
        .unwrap_or(0);
    let mut colour_sums = vec![DVec3::ZERO; sfm.points.len()];
    let mut train_ordinal = 0;
    let total = synth.views.len() as u64;
    for (i, view) in synth.views.iter().enumerate() {
        let r = synth.render(view);
        let (prior_depth, prior_normal) = synth.priors(view, &r);
        write_view(&out, view, &r, &prior_depth, &prior_normal)?;
        if view.split == Split::Train {
            sfm.accumulate_colours(train_ordinal, &r.rgb, &mut colour_sums);
            train_ordinal += 1;
        }
        if i == preview {
            write_previews(&out.join("preview"), &r)?;
        }
        ctx.events.progress(i as u64 + 1, total, "render", &[]);
    }
    let colours = sfm.colours(&colour_sums);

    let train = colmap_model(&synth.split(Split::Train), Some((&sfm, &colours)));
    let val = colmap_model(&synth.split(Split::Val), None);
    for (name, model) in [("train", &train), ("val", &val)] {
        write_colmap(model, &out.join(name).join("sparse/0"), params.text)?;
    }

    let points = synth.dense_points();
    let mesh = synth.mesh();
    write_ground_truth(&out, &points, &mesh)?;
    ctx.events.info(format!(
        "ground truth: {} dense points, {} mesh triangles",
        points.len(),
        mesh.triangles.len()
    ));
    write_scene_json(&out, &synth, &sfm, points.len(), &mesh)?;
    Ok(())
}

fn main() -> ExitCode {
    stage_main::<SynthStage>()
}
