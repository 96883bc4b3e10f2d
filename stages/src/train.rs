//! The train stage's glue (`urbangs-train`): reading its optional inputs,
//! the model a run starts from, and the loop that drives the engine's
//! [`Trainer`] to the end while checkpointing into the work directory and
//! reporting progress. The optimisation itself is `urbangs_engine::train`.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use urbangs_artifacts::atomic_file::write_atomic;
use urbangs_artifacts::partition_plan::{BlockTraining, Plan};
use urbangs_artifacts::priors::Priors;
use urbangs_artifacts::scene::{Scene, Split};
use urbangs_engine::gaussians::Gaussians;
use urbangs_engine::raster::Rasterizer;
use urbangs_engine::sagp::hook::{HookOptions, ScorePruner};
use urbangs_engine::train::eval::mean_psnr_ssim;
use urbangs_engine::train::init::InitOptions;
use urbangs_engine::train::sky::{self, SkyOptions, SkySphere};
use urbangs_engine::train::trainer::{TrainConfig, TrainView, Trainer};

use crate::StageContext;

/// How a run reports and saves itself (not part of what it computes).
#[derive(clap::Args, Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
pub struct Session {
    /// Checkpoint every this many iterations (0: never)
    #[arg(long, default_value_t = 500)]
    pub checkpoint_every: u64,
    /// Progress event every this many iterations
    #[arg(long, default_value_t = 10)]
    pub progress_every: u64,
    /// Test-view PSNR in the progress every this many iterations (0: only at the end)
    #[arg(long, default_value_t = 0)]
    pub test_every: u64,
}

/// Aborts the process right after iteration `URBANGS_TRAIN_ABORT_AT` (and
/// its checkpoint, if one is due), like a kill at that point: the resume
/// tests use it to interrupt a run at exact, repeatable iterations.
fn abort_at() -> Option<u64> {
    std::env::var("URBANGS_TRAIN_ABORT_AT").ok()?.parse().ok()
}

/// A refine run's block: the plan, its index and what it trains.
pub struct Block {
    pub plan: Plan,
    pub index: usize,
    pub training: BlockTraining,
}

/// The `priors` input, if given.
pub fn read_priors(ctx: &mut StageContext) -> anyhow::Result<Option<Priors>> {
    if !ctx.has_input("priors") {
        return Ok(None);
    }
    let dir = ctx.input("priors")?;
    let priors = Priors::open(dir).with_context(|| format!("reading priors {}", dir.display()))?;
    if let Some(why) = &priors.alignment.absent {
        ctx.events.info(format!("priors: {why}"));
    }
    Ok(Some(priors))
}

/// The block of a refine run with a `plan` input: the fan-out item's, or
/// `block` when the stage runs by hand.
pub fn read_block(
    ctx: &StageContext,
    block: Option<usize>,
    model_len: usize,
) -> anyhow::Result<Block> {
    let dir = ctx.input("plan")?;
    let plan = Plan::read(dir)?;
    let index = match (ctx.item(), block) {
        (Some(item), _) => item.value["block"]
            .as_u64()
            .map(|b| b as usize)
            .context("fan-out item has no 'block' index")?,
        (None, Some(b)) => b,
        (None, None) => bail!("mode=refine with a plan needs a fan-out item or --block"),
    };
    let training = plan.block_training(dir, index, model_len)?;
    Ok(Block {
        plan,
        index,
        training,
    })
}

/// The model a fresh run starts from: the given one, or one made from the
/// scene's sparse points, with sky Gaussians when wanted. Sets the
/// densifier's background sphere wherever the model has sky Gaussians.
pub fn starting_model(
    ctx: &mut StageContext,
    (init, sky_opts): (&InitOptions, &SkyOptions),
    cfg: &mut TrainConfig,
    scene: &Scene,
    given: Option<Gaussians>,
    train: &[TrainView],
) -> Gaussians {
    // The sky sphere comes from the whole training split, so coarse and
    // every refine block agree on it.
    let scene_cams: Vec<_> = scene
        .split_indices(Split::Train)
        .into_iter()
        .map(|i| scene.views()[i].camera)
        .collect();
    let sphere = SkySphere::around(&scene_cams, &scene.points.xyz, sky_opts.sky_radius_factor);
    if let Some(model) = given {
        // A coarse model may carry sky Gaussians: keep density control off
        // their size as the coarse run did.
        let bg = sphere.background();
        if (0..model.len()).any(|i| bg.contains_background(model.mean(i))) {
            cfg.densify.background = Some(bg);
        }
        return model;
    }
    if scene.points.is_empty() {
        ctx.events
            .warn("the scene has no sparse points: random initialisation inside the camera bounds");
    }
    let b = &scene.info.bounds.cameras;
    let bounds = (b.min.map(|v| v as f32), b.max.map(|v| v as f32));
    let mut model = init.initial_model(&scene.points.xyz, &scene.points.rgb, bounds, cfg.seed);
    let (want, why) = sky_opts.wanted(train);
    if !want {
        ctx.events.info(format!("{why}: no sky Gaussians"));
        return model;
    }
    let sky = sky::sky_gaussians(&sphere, train, &sky_opts.layout, model.sh_degree);
    let c = sphere.centre;
    ctx.events.info(format!(
        "{why}: {} sky Gaussians on a sphere of radius {:.1} around ({:.2}, {:.2}, {:.2})",
        sky.len(),
        sphere.radius,
        c.x,
        c.y,
        c.z
    ));
    model.extend(&sky);
    cfg.densify.background = Some(sphere.background());
    model
}

/// What the progress log shows of a run beyond each step's losses.
struct RunLog {
    /// Views with and without priors alternate, so the set of active terms
    /// may change every iteration: each set is logged once, when it first
    /// occurs, with how often it ran at the end.
    active_seen: Vec<(String, u64)>,
    /// Start of the current rate window: time and iteration.
    window: (Instant, u64),
}

impl RunLog {
    fn new(iteration: u64) -> RunLog {
        RunLog {
            active_seen: Vec::new(),
            window: (Instant::now(), iteration),
        }
    }

    fn active(&mut self, ctx: &mut StageContext, iteration: u64, active: String) {
        match self.active_seen.iter_mut().find(|(a, _)| *a == active) {
            Some((_, n)) => *n += 1,
            None => {
                ctx.events
                    .info(format!("iteration {iteration}: active terms {active}"));
                self.active_seen.push((active, 1));
            }
        }
    }

    fn pruned(ctx: &mut StageContext, iteration: u64, removed: usize, scorer: &ScorePruner) {
        let name = scorer.method.name();
        match &scorer.last_error {
            Some(e) => ctx.events.warn(format!(
                "iteration {iteration}: pruning hook ({name}) could not score the model, kept every Gaussian: {e}"
            )),
            None => ctx.events.info(format!(
                "iteration {iteration}: pruning hook ({name}) removed {removed} Gaussians"
            )),
        }
    }

    /// Iterations per second since the last call.
    fn rate(&mut self, iteration: u64) -> f64 {
        let dt = self.window.0.elapsed().as_secs_f64();
        let its = (iteration - self.window.1) as f64 / dt.max(1e-9);
        self.window = (Instant::now(), iteration);
        its
    }

    fn finish(&self, ctx: &mut StageContext) {
        if self.active_seen.len() > 1 {
            let runs: Vec<String> = self
                .active_seen
                .iter()
                .map(|(a, n)| format!("{a} ×{n}"))
                .collect();
            ctx.events
                .info(format!("active terms over the run: {}", runs.join("; ")));
        }
    }
}

/// Trains to the end with the pruning hook `hook`, checkpointing to `ckpt`
/// (tagged with `inputs_id`) and logging progress.
pub fn train_to_end<R: Rasterizer>(
    ctx: &mut StageContext,
    (session, hook): (&Session, &HookOptions),
    trainer: &mut Trainer,
    raster: &R,
    (train, test): (&[TrainView], &[TrainView]),
    (ckpt, inputs_id): (&Path, &str),
) -> anyhow::Result<()> {
    let mut scorer = hook.pruner();
    let mut log = RunLog::new(trainer.iteration);
    let abort_at = abort_at();
    let total = trainer.config.iterations;
    while !trainer.done() {
        let r = trainer.step(train, &mut scorer)?;
        log.active(ctx, r.iteration, r.active.describe());
        if let Some(n) = r.pruned {
            RunLog::pruned(ctx, r.iteration, n, &scorer);
        }
        if r.iteration % session.progress_every.max(1) == 0 || trainer.done() {
            let t = &r.terms;
            let mut metrics = vec![
                ("loss", t.total),
                ("l1", t.l1),
                ("ssim", t.ssim),
                ("normal", t.normal),
                ("dnormal", t.dnormal),
                ("inv_depth", t.inv_depth),
                ("flatten", t.flatten),
                ("gaussians", r.gaussians as f64),
                ("it_per_s", log.rate(r.iteration)),
            ];
            if session.test_every > 0 && r.iteration % session.test_every == 0 && !test.is_empty() {
                let bg = trainer.config.background;
                let state = trainer.state()?;
                metrics.push((
                    "test_psnr",
                    mean_psnr_ssim(raster, &state.model, test, bg)?.0,
                ));
            }
            ctx.events
                .progress(r.iteration, total, "iterations", &metrics);
        }
        if session.checkpoint_every > 0
            && r.iteration % session.checkpoint_every == 0
            && !trainer.done()
        {
            write_atomic(ckpt, &trainer.checkpoint(inputs_id)?)
                .with_context(|| format!("writing the checkpoint {}", ckpt.display()))?;
        }
        if abort_at == Some(r.iteration) {
            ctx.events.warn(format!(
                "URBANGS_TRAIN_ABORT_AT: aborting after iteration {}",
                r.iteration
            ));
            std::process::abort();
        }
    }
    log.finish(ctx);
    Ok(())
}
