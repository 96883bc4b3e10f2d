//! One training run as a resumable state machine: [`Trainer::step`] does one
//! 3DGS iteration (pick a view, a [`TrainingEngine`] step — render,
//! objective, backward, Adam —, density control, pruning hooks on schedule)
//! and [`Trainer::checkpoint`] / [`Trainer::resume`] turn the complete
//! state into bytes and back. The trainer owns the schedules, the RNG, the
//! view order and the loss curve; the engine owns the per-Gaussian state.
//!
//! Everything that influences later iterations — parameters, Adam moments,
//! densification statistics, the RNG (stream position), the shuffled view
//! stack, the loss curve — is part of the state, and every computation is
//! deterministic on the CPU engine, so a resumed run ends with the same bits
//! as an uninterrupted one.
//!
//! Order inside an iteration (1-based `it`, as 3DGS counts): learning rates
//! and active SH degree for `it`; render the next view; evaluate the
//! objective (geometry terms once `it > geometry_from`); backward; reject
//! non-finite gradients (naming the iteration and parameter group); Adam
//! step; gather densification statistics; densify / reset opacity on
//! schedule; pruning hook on schedule. 3DGS densifies *before* its optimiser
//! step, which then skips the re-created tensors; stepping first keeps the
//! gradients aligned with the Gaussians they belong to.

use std::borrow::Cow;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::checkpoint::{self, Buffer, CheckpointError};
use super::engine::{StepInput, TrainState, TrainingEngine};
use super::host::HostEngine;
use crate::camera::Camera;
use crate::densify::{
    BackgroundSphere, DensifyConfig, DensifyReport, DensifySchedule, DensifyStats, PruneSchedule,
    PruneScorer, SizePruneStart, Visibility,
};
use crate::gaussians::Gaussians;
use crate::image::ImageF32;
use crate::loss::objective::{ActiveTerms, LossConfig, LossError, LossTerms};
use crate::optim::adam::Moments;
use crate::optim::{Adam, AdamConfig, OptimConfig};
use crate::raster::{CpuRasterizer, RasterError, RenderOptions};

/// A training view: the photograph, its camera and optional priors/mask.
#[derive(Clone, Debug)]
pub struct TrainView {
    pub name: String,
    pub camera: Camera,
    /// Linear RGB in `[0, 1]`, at the camera's resolution.
    pub image: ImageF32,
    /// Pixels the geometry terms may use (`None`: all).
    pub mask: Option<Vec<bool>>,
    /// Camera-frame normal prior (3 channels), see [`Priors`].
    pub prior_normal: Option<ImageF32>,
    /// Aligned inverse-depth prior (1 channel; ≤ 0 = sky / none).
    pub prior_inv_depth: Option<ImageF32>,
}

/// Parameters of a run. Every field is a stage parameter (the train stage
/// flattens this struct), except what the stage sets from the scene at run
/// time (the densifier's background sphere) and the SSIM convention.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, clap::Args)]
pub struct TrainConfig {
    /// Total iterations
    #[arg(long, default_value_t = 30_000)]
    pub iterations: u64,
    /// Seed of the view order and of the split samples
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten)]
    #[serde(flatten)]
    pub optim: OptimConfig,
    #[command(flatten)]
    #[serde(flatten)]
    pub adam: AdamConfig,
    #[command(flatten)]
    #[serde(flatten)]
    pub densify: DensifyConfig,
    /// Adaptive density control on/off (off keeps the initial Gaussians: no clone, split, prune or reset)
    #[arg(
        long = "densify",
        id = "densify",
        default_value_t = true,
        action = clap::ArgAction::Set
    )]
    #[serde(rename = "densify")]
    pub densify_enabled: bool,
    /// Floor of the scaled densification interval (3DGS: 100 at 30k)
    #[arg(long, default_value_t = 100)]
    pub densify_min_interval: u64,
    /// Floor of the scaled opacity-reset interval (3DGS: 3000 at 30k)
    #[arg(long, default_value_t = 1000)]
    pub opacity_reset_min_interval: u64,
    /// When size pruning starts: reset (after this run's first opacity reset; none in runs densifying for less than its floor) or scaled (3DGS's first reset scaled to the run length, not floored)
    #[arg(long, value_enum, default_value_t = SizePruneStart::Reset)]
    #[serde(default)]
    pub size_prune_from: SizePruneStart,
    /// Opacities are clamped to this at every reset (3DGS: 0.01)
    #[arg(long, default_value_t = 0.01)]
    pub opacity_reset_value: f32,
    #[command(flatten)]
    #[serde(flatten)]
    pub loss: LossConfig,
    /// Geometry terms from this fraction of training on
    #[arg(long, default_value_t = 0.2)]
    pub geometry_from: f64,
    /// Pruning hooks at these fractions of training, comma separated (paper: 0.2333,0.5,0.8333)
    #[arg(long = "prune-at", id = "prune_at", default_value = "")]
    #[serde(rename = "prune_at")]
    pub prune: PruneSchedule,
    /// Background colour (r,g,b in [0,1])
    #[arg(long, value_parser = crate::config::parse_rgb, default_value = "0,0,0")]
    #[serde(with = "crate::config::rgb_string")]
    pub background: [f32; 3],
    /// A loss-curve point every this many iterations
    #[arg(long, default_value_t = 10)]
    pub curve_every: u64,
}

impl Default for TrainConfig {
    fn default() -> TrainConfig {
        crate::config::defaults()
    }
}

impl TrainConfig {
    pub fn densify_schedule(&self) -> DensifySchedule {
        DensifySchedule::scaled(
            self.iterations,
            self.densify_min_interval,
            self.opacity_reset_min_interval,
            self.size_prune_from,
        )
    }

    /// Last iteration without geometry terms.
    pub fn geometry_from_iteration(&self) -> u64 {
        (self.geometry_from.clamp(0.0, 1.0) * self.iterations as f64).round() as u64
    }
}

/// One point of the loss curves in `train_stats.json`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    pub iteration: u64,
    pub gaussians: usize,
    pub terms: LossTerms,
    /// PSNR (dB) of this iteration's training view, rendered as the loss saw
    /// it, against its image: the training curve of the report. 0 in
    /// checkpoints written before it was recorded.
    #[serde(default)]
    pub psnr: f64,
}

/// What one iteration did (for progress events and logs).
#[derive(Clone, Debug)]
pub struct StepReport {
    pub iteration: u64,
    pub view: usize,
    pub terms: LossTerms,
    pub active: ActiveTerms,
    pub gaussians: usize,
    pub densified: Option<DensifyReport>,
    pub opacity_reset: bool,
    /// Gaussians removed by the pruning hook at this iteration.
    pub pruned: Option<usize>,
}

/// Why training stopped.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("iteration {iteration}: rendering view '{view}' failed: {source}")]
    Raster {
        iteration: u64,
        view: String,
        source: RasterError,
    },
    #[error("iteration {iteration}: loss on view '{view}': {source}")]
    Loss {
        iteration: u64,
        view: String,
        source: LossError,
    },
    #[error(
        "iteration {iteration}: non-finite {what} in parameter group '{group}' (Gaussian {gaussian}) on view '{view}'; the last checkpoint is kept — lower the learning rates or the loss weights and rerun"
    )]
    NonFinite {
        iteration: u64,
        view: String,
        what: &'static str,
        group: &'static str,
        gaussian: usize,
    },
    #[error(
        "iteration {iteration}: the loss is not finite ({value}) on view '{view}'; the last checkpoint is kept"
    )]
    NonFiniteLoss {
        iteration: u64,
        view: String,
        value: f64,
    },
    #[error("training needs at least one view")]
    NoViews,
    /// A device engine failed outside a step (density control, download).
    #[error("training engine: {0}")]
    Engine(String),
    #[error("the model has no Gaussians to train")]
    Empty,
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error(
        "the checkpoint was written by a run with different parameters or inputs ({0}); delete the work directory to start over"
    )]
    Mismatch(String),
}

/// A training run.
pub struct Trainer {
    pub config: TrainConfig,
    /// Scene extent (learning rates and density thresholds scale with it).
    pub extent: f64,
    /// Completed iterations.
    pub iteration: u64,
    /// Owns the per-Gaussian state (parameters, moments, statistics).
    pub engine: Box<dyn TrainingEngine>,
    /// The model's stored SH degree (the active one rises to it).
    pub sh_degree: u32,
    pub rng: ChaCha8Rng,
    /// Views left in the current epoch, popped from the back.
    pub view_stack: Vec<u32>,
    pub curve: Vec<CurvePoint>,
    /// Host↔device bytes of the steady-state steps, and their count.
    transfer: (u64, u64),
}

impl Trainer {
    /// A fresh run from `model` on the CPU engine; `frozen` marks
    /// Gaussians kept fixed.
    pub fn new(
        config: TrainConfig,
        model: Gaussians,
        frozen: Option<Vec<bool>>,
        extent: f64,
    ) -> Trainer {
        let state = TrainState::new(config.adam, model, frozen);
        Trainer::with_engine(config, cpu_engine(state), extent)
    }

    /// A fresh run on `engine` (which holds the starting state).
    pub fn with_engine(
        config: TrainConfig,
        engine: Box<dyn TrainingEngine>,
        extent: f64,
    ) -> Trainer {
        Trainer {
            sh_degree: engine.sh_degree(),
            engine,
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            view_stack: Vec::new(),
            curve: Vec::new(),
            iteration: 0,
            extent,
            config,
            transfer: (0, 0),
        }
    }

    pub fn done(&self) -> bool {
        self.iteration >= self.config.iterations
    }

    /// Render settings at the current iteration.
    pub fn render_options(&self, iteration: u64) -> RenderOptions {
        RenderOptions {
            sh_degree: Some(self.config.optim.sh_degree(iteration, self.sh_degree)),
            background: self.config.background,
            ..RenderOptions::default()
        }
    }

    fn next_view(&mut self, count: usize) -> usize {
        if self.view_stack.is_empty() {
            self.view_stack = (0..count as u32).collect();
            // Fisher–Yates with the run's RNG (deterministic, resumable).
            for i in (1..count).rev() {
                let j = self.rng.random_range(0..=i);
                self.view_stack.swap(i, j);
            }
        }
        self.view_stack.pop().expect("refilled above") as usize
    }

    /// One iteration. `pruner` decides what the pruning hook removes.
    pub fn step(
        &mut self,
        views: &[TrainView],
        pruner: &mut dyn PruneScorer,
    ) -> Result<StepReport, TrainError> {
        if views.is_empty() {
            return Err(TrainError::NoViews);
        }
        if self.engine.is_empty() {
            return Err(TrainError::Empty);
        }
        let it = self.iteration + 1;
        let cfg = self.config.clone();
        let vi = self.next_view(views.len());
        let view = &views[vi];
        let schedule = cfg.densify_schedule();
        let gather = cfg.densify_enabled && schedule.gathering(it);
        let densify_now = gather && schedule.densify_at(it);
        let reset_now = gather && schedule.reset_at(it);
        let prune_now = cfg.prune.iterations(cfg.iterations).contains(&it);
        let curve_now = it.is_multiple_of(cfg.curve_every.max(1)) || it == cfg.iterations;
        let bytes_before = self.engine.transferred_bytes();
        let out = self.engine.step(&StepInput {
            iteration: it,
            view_index: vi,
            view,
            options: self.render_options(it),
            rates: cfg.optim.rates(it, cfg.iterations, self.extent),
            loss: cfg.loss,
            geometry: it > cfg.geometry_from_iteration(),
            gather,
            want_psnr: curve_now,
        })?;

        // Density control.
        let mut densified = None;
        if densify_now {
            let densify = cfg
                .densify
                .for_step(self.engine.len(), schedule.steps_from(it));
            densified = Some(self.engine.densify_and_prune(
                &densify,
                self.extent as f32,
                schedule.prune_big(it),
                &mut self.rng,
            )?);
        }
        if reset_now {
            self.engine.reset_opacity(cfg.opacity_reset_value)?;
        }

        // Pruning hook.
        let mut pruned = None;
        if prune_now {
            let visibility = self.visibility(views, it)?;
            let state = self.engine.state()?;
            let mut keep = pruner.keep(&state.model, &visibility);
            for (k, &f) in keep.iter_mut().zip(&state.frozen) {
                *k |= f;
            }
            drop(state);
            pruned = Some(self.engine.prune(&keep)?);
        }

        self.iteration = it;
        let steady = !(densify_now || reset_now || prune_now || curve_now || out.warm_up);
        if steady && let (Some(a), Some(b)) = (bytes_before, self.engine.transferred_bytes()) {
            self.transfer.0 += b - a;
            self.transfer.1 += 1;
        }
        if curve_now {
            self.curve.push(CurvePoint {
                iteration: it,
                gaussians: self.engine.len(),
                terms: out.terms,
                psnr: out.psnr.unwrap_or(0.0),
            });
        }
        Ok(StepReport {
            iteration: it,
            view: vi,
            terms: out.terms,
            active: out.active,
            gaussians: self.engine.len(),
            densified,
            opacity_reset: reset_now,
            pruned,
        })
    }

    /// Mean host↔device bytes of the steps that were not densification,
    /// opacity-reset, pruning, loss-curve or warm-up steps; `None` on
    /// an engine without a device or before such a step.
    pub fn transfer_bytes_per_step(&self) -> Option<f64> {
        (self.transfer.1 > 0).then(|| self.transfer.0 as f64 / self.transfer.1 as f64)
    }

    /// Per-Gaussian hits and `Σ αT` over all training views (forward only),
    /// what pruning scorers read.
    pub fn visibility(&mut self, views: &[TrainView], it: u64) -> Result<Visibility, TrainError> {
        let options = self.render_options(it);
        let cameras: Vec<&Camera> = views.iter().map(|v| &v.camera).collect();
        self.engine
            .visibility(&cameras, &options)
            .map_err(|e| TrainError::Raster {
                iteration: it,
                view: views[e.index].name.clone(),
                source: e.source,
            })
    }

    /// The engine's whole state in host memory (a download on a device
    /// engine).
    pub fn state(&self) -> Result<Cow<'_, TrainState>, TrainError> {
        self.engine.state()
    }

    /// The Gaussians this run owns (all but the frozen ones).
    pub fn owned_model(&self) -> Result<Gaussians, TrainError> {
        Ok(self.state()?.owned_model())
    }

    /// The complete state as bytes. `inputs` identifies the data the run
    /// trains on (e.g. input artifact hashes) and is checked on resume.
    pub fn checkpoint(&self, inputs: &str) -> Result<Vec<u8>, TrainError> {
        let state = self.state()?;
        let meta = Meta {
            config: self.config.clone(),
            background: self.config.densify.background,
            inputs: inputs.to_string(),
            extent: self.extent,
            iteration: self.iteration,
            sh_degree: state.model.sh_degree,
            adam_step: state.adam.step,
            rng_seed: self.rng.get_seed(),
            rng_stream: self.rng.get_stream(),
            rng_word_pos: split_u128(self.rng.get_word_pos()),
            curve: self.curve.clone(),
            transfer: self.transfer,
        };
        let m = &state.model;
        let a = &state.adam;
        let s = &state.stats;
        let mut buffers: Vec<(&str, Buffer)> = vec![
            ("means", Buffer::F32(m.means.clone())),
            ("log_scales", Buffer::F32(m.log_scales.clone())),
            ("quats", Buffer::F32(m.quats.clone())),
            ("opacity_logits", Buffer::F32(m.opacity_logits.clone())),
            ("sh", Buffer::F32(m.sh.clone())),
        ];
        for (name, mo) in [
            ("means", &a.means),
            ("log_scales", &a.log_scales),
            ("quats", &a.quats),
            ("opacity_logits", &a.opacity_logits),
            ("sh", &a.sh),
        ] {
            buffers.push((adam_name(name, 'm'), Buffer::F32(mo.m.clone())));
            buffers.push((adam_name(name, 'v'), Buffer::F32(mo.v.clone())));
        }
        buffers.push(("stats.grad_accum", Buffer::F32(s.grad_accum.clone())));
        buffers.push(("stats.denom", Buffer::U32(s.denom.clone())));
        buffers.push(("stats.max_radii", Buffer::F32(s.max_radii.clone())));
        buffers.push(("frozen", Buffer::Bool(state.frozen.clone())));
        buffers.push(("view_stack", Buffer::U32(self.view_stack.clone())));
        Ok(checkpoint::encode(&meta, &buffers))
    }

    /// Rebuilds a run on the CPU engine from [`Trainer::checkpoint`] bytes,
    /// refusing one taken with other parameters or inputs.
    pub fn resume(config: &TrainConfig, inputs: &str, bytes: &[u8]) -> Result<Trainer, TrainError> {
        Trainer::resume_with(config, inputs, bytes, |state| Ok(cpu_engine(state)))
    }

    /// [`Trainer::resume`] on the engine `open` builds from the
    /// checkpoint's state.
    pub fn resume_with(
        config: &TrainConfig,
        inputs: &str,
        bytes: &[u8],
        open: impl FnOnce(TrainState) -> Result<Box<dyn TrainingEngine>, TrainError>,
    ) -> Result<Trainer, TrainError> {
        let (meta, buffers): (Meta, _) = checkpoint::decode(bytes)?;
        let mut saved = meta.config.clone();
        saved.densify.background = meta.background;
        if &saved != config {
            return Err(TrainError::Mismatch("parameters differ".into()));
        }
        if meta.inputs != inputs {
            return Err(TrainError::Mismatch("inputs differ".into()));
        }
        let mut bufs = buffers.into_iter();
        let mut next = |want: &str| -> Result<Buffer, TrainError> {
            match bufs.next() {
                Some((name, b)) if name == want => Ok(b),
                other => Err(CheckpointError::Header(format!(
                    "expected buffer '{want}', found {:?}",
                    other.map(|o| o.0)
                ))
                .into()),
            }
        };
        let f32s = |b: Buffer, name: &str| match b {
            Buffer::F32(v) => Ok(v),
            _ => Err(TrainError::from(CheckpointError::Header(format!(
                "buffer '{name}' is not f32"
            )))),
        };
        let mut model = Gaussians::empty(meta.sh_degree);
        model.means = f32s(next("means")?, "means")?;
        model.log_scales = f32s(next("log_scales")?, "log_scales")?;
        model.quats = f32s(next("quats")?, "quats")?;
        model.opacity_logits = f32s(next("opacity_logits")?, "opacity_logits")?;
        model.sh = f32s(next("sh")?, "sh")?;
        model
            .validate()
            .map_err(|e| TrainError::from(CheckpointError::Header(format!("model: {e}"))))?;
        let mut adam = Adam::new(config.adam, &model);
        adam.step = meta.adam_step;
        let mut moments = Vec::new();
        for name in ["means", "log_scales", "quats", "opacity_logits", "sh"] {
            let m = f32s(next(adam_name(name, 'm'))?, name)?;
            let v = f32s(next(adam_name(name, 'v'))?, name)?;
            moments.push(Moments { m, v });
        }
        let mut it = moments.into_iter();
        for slot in [
            &mut adam.means,
            &mut adam.log_scales,
            &mut adam.quats,
            &mut adam.opacity_logits,
            &mut adam.sh,
        ] {
            let mo = it.next().expect("five groups");
            if mo.m.len() != slot.m.len() || mo.v.len() != slot.v.len() {
                return Err(CheckpointError::Buffer {
                    name: "adam".into(),
                    got: mo.m.len(),
                    want: slot.m.len(),
                }
                .into());
            }
            *slot = mo;
        }
        let grad_accum = f32s(next("stats.grad_accum")?, "stats.grad_accum")?;
        let denom = match next("stats.denom")? {
            Buffer::U32(v) => v,
            _ => return Err(CheckpointError::Header("stats.denom is not u32".into()).into()),
        };
        let max_radii = f32s(next("stats.max_radii")?, "stats.max_radii")?;
        let frozen = match next("frozen")? {
            Buffer::Bool(v) => v,
            _ => return Err(CheckpointError::Header("frozen is not bool".into()).into()),
        };
        let view_stack = match next("view_stack")? {
            Buffer::U32(v) => v,
            _ => return Err(CheckpointError::Header("view_stack is not u32".into()).into()),
        };
        let n = model.len();
        for (name, got) in [
            ("stats.grad_accum", grad_accum.len()),
            ("stats.denom", denom.len()),
            ("stats.max_radii", max_radii.len()),
            ("frozen", frozen.len()),
        ] {
            if got != n {
                return Err(CheckpointError::Buffer {
                    name: name.into(),
                    got,
                    want: n,
                }
                .into());
            }
        }
        let mut rng = ChaCha8Rng::from_seed(meta.rng_seed);
        rng.set_stream(meta.rng_stream);
        rng.set_word_pos(join_u128(meta.rng_word_pos));
        let engine = open(TrainState {
            model,
            adam,
            stats: DensifyStats {
                grad_accum,
                denom,
                max_radii,
            },
            frozen,
        })?;
        Ok(Trainer {
            config: saved,
            extent: meta.extent,
            iteration: meta.iteration,
            sh_degree: meta.sh_degree,
            engine,
            rng,
            view_stack,
            curve: meta.curve,
            transfer: meta.transfer,
        })
    }
}

/// The CPU engine (the reference) on `state`.
pub fn cpu_engine(state: TrainState) -> Box<dyn TrainingEngine> {
    Box::new(HostEngine::new(CpuRasterizer, "cpu", state))
}

#[derive(Serialize, Deserialize)]
struct Meta {
    config: TrainConfig,
    /// Not a parameter, so not serialised with the configuration.
    #[serde(default)]
    background: Option<BackgroundSphere>,
    inputs: String,
    extent: f64,
    iteration: u64,
    sh_degree: u32,
    adam_step: u64,
    rng_seed: [u8; 32],
    rng_stream: u64,
    rng_word_pos: [u64; 2],
    curve: Vec<CurvePoint>,
    /// Steady-state transfer bytes and steps so far (absent in checkpoints
    /// of runs that did not count them).
    #[serde(default)]
    transfer: (u64, u64),
}

fn adam_name(group: &str, which: char) -> &'static str {
    // Static names keep the buffer list allocation-free and greppable.
    match (group, which) {
        ("means", 'm') => "adam.means.m",
        ("means", _) => "adam.means.v",
        ("log_scales", 'm') => "adam.log_scales.m",
        ("log_scales", _) => "adam.log_scales.v",
        ("quats", 'm') => "adam.quats.m",
        ("quats", _) => "adam.quats.v",
        ("opacity_logits", 'm') => "adam.opacity_logits.m",
        ("opacity_logits", _) => "adam.opacity_logits.v",
        (_, 'm') => "adam.sh.m",
        _ => "adam.sh.v",
    }
}

fn split_u128(v: u128) -> [u64; 2] {
    [(v >> 64) as u64, v as u64]
}

fn join_u128(v: [u64; 2]) -> u128 {
    ((v[0] as u128) << 64) | v[1] as u128
}

/// The first non-finite parameter, as (group name, Gaussian index).
pub fn first_non_finite(m: &Gaussians) -> Option<(&'static str, usize)> {
    let k3 = m.coeffs() * 3;
    let find = |buf: &[f32], w: usize| buf.iter().position(|v| !v.is_finite()).map(|i| i / w);
    if let Some(i) = find(&m.means, 3) {
        return Some(("means", i));
    }
    if let Some(i) = find(&m.log_scales, 3) {
        return Some(("log_scales", i));
    }
    if let Some(i) = find(&m.quats, 4) {
        return Some(("quats", i));
    }
    if let Some(i) = find(&m.opacity_logits, 1) {
        return Some(("opacity_logits", i));
    }
    if let Some(p) = m.sh.iter().position(|v| !v.is_finite()) {
        let group = if p % k3 < 3 { "sh_dc" } else { "sh_rest" };
        return Some((group, p / k3));
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Intrinsics, Pose};
    use crate::densify::OpacityPruner;
    use crate::raster::Rasterizer;
    use crate::train::init;
    use glam::{DMat3, DVec3};

    /// Cameras on an arc looking at the origin from `z ≈ −4`.
    fn cameras(count: usize, w: u32, h: u32) -> Vec<Camera> {
        (0..count)
            .map(|i| {
                let a = (i as f64 / count as f64 - 0.5) * 0.8;
                let centre = DVec3::new(4.0 * a.sin(), 0.3 * a, -4.0 * a.cos());
                let forward = (-centre).normalize();
                let right = DVec3::Y.cross(forward).normalize() * -1.0;
                let down = forward.cross(right);
                // Rows of R are the camera axes in world coordinates.
                let r = DMat3::from_cols(right, down, forward).transpose();
                Camera {
                    intrinsics: Intrinsics {
                        width: w,
                        height: h,
                        fx: 40.0,
                        fy: 40.0,
                        cx: w as f64 / 2.0,
                        cy: h as f64 / 2.0,
                    },
                    pose: Pose::from_rotation_translation(r, -(r * centre)),
                }
            })
            .collect()
    }

    /// Views rendered from a "true" scene of coloured blobs.
    fn scene() -> (Vec<TrainView>, Gaussians) {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let pts: Vec<[f32; 3]> = (0..60)
            .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
            .collect();
        let cols: Vec<[f32; 3]> = (0..60)
            .map(|_| std::array::from_fn(|_| rng.random::<f32>()))
            .collect();
        let mut truth = init::from_points(&pts, &cols, 0);
        truth.opacity_logits.iter_mut().for_each(|o| *o = 2.0);
        let views = cameras(4, 40, 32)
            .into_iter()
            .enumerate()
            .map(|(i, camera)| {
                let (out, _) = CpuRasterizer
                    .forward(&truth, &camera, &RenderOptions::default())
                    .unwrap();
                TrainView {
                    name: format!("view{i}"),
                    camera,
                    image: out.rgb,
                    mask: None,
                    prior_normal: None,
                    prior_inv_depth: None,
                }
            })
            .collect();
        // Start from perturbed points with grey colour.
        let start_pts: Vec<[f32; 3]> = pts.iter().map(|p| p.map(|v| v * 0.9 + 0.05)).collect();
        let start = init::from_points(&start_pts, &vec![[0.5; 3]; 60], 1);
        (views, start)
    }

    fn config(iterations: u64) -> TrainConfig {
        TrainConfig {
            iterations,
            seed: 3,
            densify_min_interval: 5,
            opacity_reset_min_interval: 6,
            geometry_from: 0.3,
            prune: PruneSchedule {
                fractions: vec![0.5],
            },
            curve_every: 5,
            ..TrainConfig::default()
        }
    }

    fn run(trainer: &mut Trainer, views: &[TrainView], until: u64) {
        let mut pruner = OpacityPruner { ratio: 0.05 };
        while trainer.iteration < until {
            trainer.step(views, &mut pruner).unwrap();
        }
    }

    #[test]
    fn training_lowers_the_loss() {
        let (views, start) = scene();
        let mut t = Trainer::new(config(120), start, None, 4.0);
        run(&mut t, &views, 120);
        let first = t.curve.first().unwrap().terms.rgb;
        let last = t.curve.last().unwrap().terms.rgb;
        assert!(last < 0.7 * first, "rgb loss {first} -> {last}");
        let s = t.state().unwrap();
        assert_eq!(s.model.len(), s.adam.len());
        assert_eq!(s.model.len(), s.stats.len());
        assert_eq!(
            t.transfer_bytes_per_step(),
            None,
            "the CPU engine has no device"
        );
    }

    #[test]
    fn a_densification_budget_bounds_the_model_and_is_reached() {
        let (views, start) = scene();
        let mut cfg = config(120);
        cfg.prune.fractions.clear();
        let counts = |cfg: &TrainConfig| {
            let mut t = Trainer::new(cfg.clone(), start.clone(), None, 4.0);
            let mut pruner = OpacityPruner { ratio: 0.0 };
            let mut counts = Vec::new();
            while !t.done() {
                let r = t.step(&views, &mut pruner).unwrap();
                if r.densified.is_some() {
                    counts.push(r.gaussians);
                }
            }
            counts
        };
        let free = counts(&cfg);
        let grown = *free.iter().max().unwrap();
        cfg.densify.budget = (start.len() + grown) / 2;
        let budgeted = counts(&cfg);
        eprintln!("free {free:?}, budget {}: {budgeted:?}", cfg.densify.budget);
        assert!(budgeted.iter().all(|&n| n <= cfg.densify.budget));
        // Even shares: the first step may not take the whole room.
        assert!(budgeted[0] < cfg.densify.budget);
        let last = *budgeted.last().unwrap();
        assert!(
            last * 10 >= cfg.densify.budget * 9,
            "ends at {last} of a {} budget",
            cfg.densify.budget
        );
    }

    #[test]
    fn resumed_run_ends_with_the_same_bits() {
        let (views, start) = scene();
        let cfg = config(60);
        let mut straight = Trainer::new(cfg.clone(), start.clone(), None, 4.0);
        run(&mut straight, &views, 60);

        let mut first = Trainer::new(cfg.clone(), start, None, 4.0);
        run(&mut first, &views, 23);
        let bytes = first.checkpoint("inputs-v1").unwrap();
        drop(first);
        let mut resumed = Trainer::resume(&cfg, "inputs-v1", &bytes).unwrap();
        run(&mut resumed, &views, 60);
        let (r, s) = (resumed.state().unwrap(), straight.state().unwrap());
        assert_eq!(r.model, s.model);
        assert_eq!(r.adam, s.adam);
        assert_eq!(r.stats, s.stats);
        assert_eq!(resumed.curve, straight.curve);

        let other = TrainConfig {
            seed: 4,
            ..cfg.clone()
        };
        assert!(matches!(
            Trainer::resume(&other, "inputs-v1", &bytes),
            Err(TrainError::Mismatch(_))
        ));
        assert!(matches!(
            Trainer::resume(&cfg, "inputs-v2", &bytes),
            Err(TrainError::Mismatch(_))
        ));
    }

    #[test]
    fn non_finite_values_name_the_iteration_and_group() {
        let (views, start) = scene();
        let mut t = Trainer::new(config(20), start, None, 4.0);
        run(&mut t, &views, 3);
        let bytes = t.checkpoint("in").unwrap();
        let mut t = Trainer::resume_with(&t.config, "in", &bytes, |mut state| {
            state.model.log_scales[3 * 5 + 1] = f32::NAN;
            Ok(cpu_engine(state))
        })
        .unwrap();
        let err = t.step(&views, &mut OpacityPruner { ratio: 0.0 });
        let msg = err.expect_err("NaN must stop training").to_string();
        assert!(msg.contains("iteration 4"), "{msg}");
        assert!(
            msg.contains("log_scales") || msg.contains("loss is not finite"),
            "{msg}"
        );
        assert_eq!(t.iteration, 3, "a failed iteration does not count");
    }

    #[test]
    fn frozen_gaussians_stay_and_are_not_owned() {
        let (views, start) = scene();
        let n = start.len();
        let frozen: Vec<bool> = (0..n).map(|i| i % 2 == 0).collect();
        let mut t = Trainer::new(config(30), start.clone(), Some(frozen), 4.0);
        run(&mut t, &views, 30);
        let kept: Vec<usize> = (0..n).filter(|i| i % 2 == 0).collect();
        let s = t.state().unwrap();
        let frozen_now: Vec<usize> = (0..s.model.len()).filter(|&i| s.frozen[i]).collect();
        assert_eq!(s.model.select(&frozen_now), start.select(&kept));
        assert_eq!(t.owned_model().unwrap().len(), s.model.len() - kept.len());
    }
}
