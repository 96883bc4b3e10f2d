//! `urbangs-train`: scene (+ priors) → a trained Gaussian model. Used twice
//! in the pipeline: `mode=coarse` (all training views, the global model) and
//! `mode=refine` (one partition block: its views, its Gaussians trained, the
//! rest frozen, only the owned ones written). The optimisation is
//! `urbangs_engine::train`, whose configuration structs are this stage's
//! parameters; this binary loads inputs, checkpoints into the work
//! directory, reports progress and writes outputs.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use serde_json::json;
use urbangs_artifacts::atomic_file::temporary_for;
use urbangs_artifacts::model::{KIND, SCHEMA_VERSION, read_model, write_model};
use urbangs_artifacts::scene::{Scene, Split};
use urbangs_artifacts::train_views::load_train_views;
use urbangs_engine::sagp::hook::HookOptions;
use urbangs_engine::train::engine::TrainState;
use urbangs_engine::train::eval::mean_psnr_ssim;
use urbangs_engine::train::init::{self, InitOptions};
use urbangs_engine::train::sky::SkyOptions;
use urbangs_engine::train::trainer::{TrainConfig, Trainer};
use urbangs_stages::train::{Session, read_block, read_priors, starting_model, train_to_end};
use urbangs_stages::{InputDecl, Stage, StageContext, peak_rss_bytes, stage_main};
use urbangs_wgpu::{AnyRasterizer, Backend};

/// Which model a run trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
enum Mode {
    Coarse,
    Refine,
}

urbangs_engine::named_enum!(Mode, "train mode", {
    Coarse => "coarse",
    Refine => "refine",
});

#[derive(clap::Args, Serialize, Deserialize, Clone, Debug)]
struct TrainParams {
    /// coarse (all training views, global model) or refine (one partition block)
    #[arg(long, value_enum, default_value_t = Mode::Coarse)]
    mode: Mode,
    /// When above 0, train this many iterations per training view instead of `iterations` (a refine block then gets iterations in proportion to its views, so every view is visited as often as in a one-block run)
    #[arg(long, default_value_t = 0.0)]
    iterations_per_view: f64,
    #[command(flatten)]
    #[serde(flatten)]
    train: TrainConfig,
    #[command(flatten)]
    #[serde(flatten)]
    init: InitOptions,
    #[command(flatten)]
    #[serde(flatten)]
    sky: SkyOptions,
    #[command(flatten)]
    #[serde(flatten)]
    hook: HookOptions,
    #[command(flatten)]
    #[serde(flatten)]
    session: Session,
    /// Engine (auto: wgpu on a real GPU, else cpu); the pipeline passes ${engine.backend}
    #[arg(long, value_enum, default_value_t = Backend::Cpu)]
    backend: Backend,
    /// refine: block index when not given by the fan-out item
    #[arg(long)]
    block: Option<usize>,
}

/// Far beyond any schedule (the paper trains 30k per block); a larger
/// value is a typo.
const MAX_ITERATIONS: u64 = 100_000_000;
const MAX_ITERATIONS_PER_VIEW: f64 = 1_000_000.0;

struct Train;

impl Stage for Train {
    const NAME: &'static str = "train";
    const ABOUT: &'static str = "Train 3D Gaussians with the UrbanGS Depth-Consistent D-Normal regulariser (coarse: global model; refine: one partition block), resumable from the work directory";
    const INPUTS: &'static [InputDecl] = &[
        InputDecl {
            name: "scene",
            help: "Scene artifact (colmap-import)",
            required: true,
        },
        InputDecl {
            name: "priors",
            help: "Aligned monocular priors (align-priors); without it L_n and L_id are off and L_dn is self-supervised",
            required: false,
        },
        InputDecl {
            name: "model",
            help: "Starting model (refine: the coarse/pruned model)",
            required: false,
        },
        InputDecl {
            name: "plan",
            help: "Partition plan (refine); without it the block is everything",
            required: false,
        },
    ];
    const OUTPUT_KIND: &'static str = KIND;
    const OUTPUT_SCHEMA: u32 = SCHEMA_VERSION;
    type Params = TrainParams;

    fn validate(p: &TrainParams) -> anyhow::Result<()> {
        if !(1..=MAX_ITERATIONS).contains(&p.train.iterations) {
            bail!(
                "iterations = {} is outside 1..={MAX_ITERATIONS}",
                p.train.iterations
            );
        }
        if !(0.0..=MAX_ITERATIONS_PER_VIEW).contains(&p.iterations_per_view) {
            bail!(
                "iterations_per_view = {} is outside 0..={MAX_ITERATIONS_PER_VIEW}",
                p.iterations_per_view
            );
        }
        Ok(())
    }

    fn run(ctx: &mut StageContext, p: &TrainParams) -> anyhow::Result<()> {
        let started = Instant::now();
        Self::validate(p)?;
        let mut cfg = p.train.clone();
        let refine = p.mode == Mode::Refine;
        let raster = AnyRasterizer::open(p.backend, ctx.device()).map_err(anyhow::Error::msg)?;
        ctx.events.info(format!("engine: {}", raster.describe()));
        let scene_dir = ctx.input("scene")?.to_owned();
        let scene = Scene::read(&scene_dir)
            .with_context(|| format!("reading the scene artifact {}", scene_dir.display()))?;
        let priors = read_priors(ctx)?;

        let mut given = None;
        if refine || ctx.has_input("model") {
            let dir = ctx
                .input("model")
                .context("mode=refine needs the model input")?;
            let (model, _) =
                read_model(dir).with_context(|| format!("reading model {}", dir.display()))?;
            given = Some(model);
        }
        let block = match &given {
            Some(m) if refine && ctx.has_input("plan") => Some(read_block(ctx, p.block, m.len())?),
            _ => None,
        };

        let block_views = block.as_ref().map(|b| b.training.views.as_slice());
        let train = load_train_views(&scene, priors.as_ref(), Split::Train, block_views)?;
        let test = load_train_views(&scene, None, Split::Test, None)?;
        if train.is_empty() {
            bail!("no training views (the scene has no train split, or the block has no views)");
        }
        let with_priors = train
            .iter()
            .filter(|v| v.prior_inv_depth.is_some() || v.prior_normal.is_some())
            .count();
        ctx.events.info(format!(
            "{} training views ({with_priors} with priors), {} test views",
            train.len(),
            test.len()
        ));
        if p.iterations_per_view > 0.0 {
            cfg.iterations = ((p.iterations_per_view * train.len() as f64).round() as u64).max(1);
            ctx.events.info(format!(
                "{} iterations ({} per view × {} views)",
                cfg.iterations,
                p.iterations_per_view,
                train.len()
            ));
        }

        let cams: Vec<_> = train.iter().map(|v| v.camera).collect();
        let extent = init::scene_extent(&cams);
        let model = starting_model(ctx, (&p.init, &p.sky), &mut cfg, &scene, given, &train);
        let frozen = block.as_ref().map(|b| b.training.frozen.clone());

        // Resume from the work directory when a matching checkpoint exists.
        let inputs_id = serde_json::to_string(&ctx.spec.input_hashes).unwrap_or_default();
        std::fs::create_dir_all(ctx.work_dir())?;
        let ckpt: PathBuf = ctx.work_dir().join("checkpoint.bin");
        // A run killed mid-write leaves its torn temporary behind.
        let _ = std::fs::remove_file(temporary_for(&ckpt));
        let mut trainer = match std::fs::read(&ckpt) {
            Ok(bytes) => {
                let t =
                    Trainer::resume_with(&cfg, &inputs_id, &bytes, |s| raster.training_engine(s))
                        .with_context(|| format!("resuming from {}", ckpt.display()))?;
                ctx.events
                    .info(format!("resuming from iteration {}", t.iteration));
                t
            }
            Err(_) => Trainer::with_engine(
                cfg.clone(),
                raster.training_engine(TrainState::new(cfg.adam, model, frozen))?,
                extent,
            ),
        };
        train_to_end(
            ctx,
            (&p.session, &p.hook),
            &mut trainer,
            &raster,
            (&train, &test),
            (&ckpt, &inputs_id),
        )?;

        // Outputs: the owned Gaussians (refine) or the whole model.
        let state = trainer.state()?;
        let out_model = match &block {
            Some(b) => state.model.select(&b.plan.owned_after_refine(
                b.index,
                &state.model,
                &state.frozen,
            )),
            None => state.owned_model(),
        };
        let (test_psnr, test_ssim) = mean_psnr_ssim(&raster, &state.model, &test, cfg.background)?;
        let wall = started.elapsed().as_secs_f64();
        let info = json!({
            "mode": p.mode,
            "engine": raster.describe(),
            "iterations": cfg.iterations,
            "block": block.as_ref().map(|b| b.index),
            "test_psnr": test_psnr,
            "test_ssim": test_ssim,
        });
        write_model(ctx.out_dir(), &out_model, info)?;
        ctx.write_timings(&json!({
            "wall_time_s": wall,
            "iterations_per_s": cfg.iterations as f64 / wall,
            "peak_rss_bytes": peak_rss_bytes(),
        }))?;
        let stats = json!({
            "iterations": cfg.iterations,
            "final_gaussians": out_model.len(),
            "trained_gaussians": state.model.len(),
            "test_psnr": test_psnr,
            "test_ssim": test_ssim,
            "test_views": test.len(),
            "train_views": train.len(),
            "views_with_priors": with_priors,
            "config": cfg,
            "loss_curves": trainer.curve,
            "device_transfer_bytes_per_step": trainer.transfer_bytes_per_step(),
        });
        let stats_path = ctx.out_dir().join("train_stats.json");
        std::fs::write(&stats_path, serde_json::to_string_pretty(&stats)?)
            .with_context(|| format!("writing {}", stats_path.display()))?;
        ctx.events.info(format!(
            "done: {} Gaussians, test PSNR {test_psnr:.2} dB, SSIM {test_ssim:.4}, {wall:.1} s",
            out_model.len()
        ));
        let _ = std::fs::remove_file(&ckpt);
        Ok(())
    }
}

fn main() -> ExitCode {
    stage_main::<Train>()
}
