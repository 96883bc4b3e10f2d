//! One training run as a resumable state machine: [`Trainer::step`] does one
//! 3DGS iteration (pick a view, render, objective, backward, Adam, density
//! control, pruning hooks) and [`Trainer::checkpoint`] / [`Trainer::resume`]
//! turn the complete state into bytes and back.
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

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::checkpoint::{self, Buffer, CheckpointError};
use crate::camera::Camera;
use crate::densify::{
    self, DensifyConfig, DensifyReport, DensifySchedule, DensifyStats, PruneSchedule, PruneScorer,
    Visibility,
};
use crate::gaussians::Gaussians;
use crate::image::ImageF32;
use crate::loss::objective::{
    self, ActiveTerms, LossConfig, LossError, LossInputs, LossTerms, Priors,
};
use crate::optim::adam::{Moments, NonFinite};
use crate::optim::{Adam, AdamConfig, GradRefs, OptimConfig};
use crate::raster::{GaussianGrads, OutputGrads, RasterError, Rasterizer, RenderOptions};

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

/// Parameters of a run (every field is a stage param).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub iterations: u64,
    pub seed: u64,
    pub optim: OptimConfig,
    pub adam: AdamConfig,
    pub densify: DensifyConfig,
    /// `false` keeps the initial set of Gaussians (no clone/split/prune/reset).
    pub densify_enabled: bool,
    /// Lower bounds of the scaled densification and opacity-reset
    /// intervals ([`DensifySchedule::scaled`]).
    pub densify_min_interval: u64,
    pub opacity_reset_min_interval: u64,
    /// Opacities are clamped to this at every reset (3DGS: 0.01).
    pub opacity_reset_value: f32,
    pub loss: LossConfig,
    /// Geometry terms run from this fraction of the iterations on.
    pub geometry_from: f64,
    /// Fractions of training at which the pruning hook runs.
    pub prune: PruneSchedule,
    pub background: [f32; 3],
    /// A loss-curve point is recorded every this many iterations.
    pub curve_every: u64,
}

impl Default for TrainConfig {
    fn default() -> TrainConfig {
        TrainConfig {
            iterations: 30_000,
            seed: 0,
            optim: OptimConfig::default(),
            adam: AdamConfig::default(),
            densify: DensifyConfig::default(),
            densify_enabled: true,
            densify_min_interval: 100,
            opacity_reset_min_interval: 1000,
            opacity_reset_value: 0.01,
            loss: LossConfig::default(),
            geometry_from: 0.2,
            prune: PruneSchedule { fractions: vec![] },
            background: [0.0; 3],
            curve_every: 10,
        }
    }
}

impl TrainConfig {
    pub fn densify_schedule(&self) -> DensifySchedule {
        DensifySchedule::scaled(
            self.iterations,
            self.densify_min_interval,
            self.opacity_reset_min_interval,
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
    pub model: Gaussians,
    pub adam: Adam,
    pub stats: DensifyStats,
    /// Gaussians that are rendered but not optimised (block refinement).
    pub frozen: Vec<bool>,
    pub rng: ChaCha8Rng,
    /// Views left in the current epoch, popped from the back.
    pub view_stack: Vec<u32>,
    pub curve: Vec<CurvePoint>,
}

impl Trainer {
    /// A fresh run from `model`; `frozen` marks Gaussians kept fixed.
    pub fn new(
        config: TrainConfig,
        model: Gaussians,
        frozen: Option<Vec<bool>>,
        extent: f64,
    ) -> Trainer {
        let n = model.len();
        Trainer {
            adam: Adam::new(config.adam, &model),
            stats: DensifyStats::new(n),
            frozen: frozen.unwrap_or_else(|| vec![false; n]),
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            view_stack: Vec::new(),
            curve: Vec::new(),
            iteration: 0,
            extent,
            model,
            config,
        }
    }

    pub fn done(&self) -> bool {
        self.iteration >= self.config.iterations
    }

    /// Render settings at the current iteration.
    pub fn render_options(&self, iteration: u64) -> RenderOptions {
        RenderOptions {
            sh_degree: Some(self.config.optim.sh_degree(iteration, self.model.sh_degree)),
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
    pub fn step<R: Rasterizer>(
        &mut self,
        raster: &R,
        views: &[TrainView],
        pruner: &mut dyn PruneScorer,
    ) -> Result<StepReport, TrainError> {
        if views.is_empty() {
            return Err(TrainError::NoViews);
        }
        if self.model.is_empty() {
            return Err(TrainError::Empty);
        }
        let it = self.iteration + 1;
        let cfg = self.config.clone();
        let lr = cfg.optim.rates(it, cfg.iterations, self.extent);
        let vi = self.next_view(views.len());
        let view = &views[vi];
        let name = || view.name.clone();
        let options = self.render_options(it);
        let (out, ctx) = raster
            .forward(&self.model, &view.camera, &options)
            .map_err(|source| TrainError::Raster {
                iteration: it,
                view: name(),
                source,
            })?;
        let loss = objective::evaluate(
            &cfg.loss,
            &LossInputs {
                rgb: &out.rgb,
                alpha: &out.alpha,
                depth: &out.depth,
                normal: &out.normal,
                target: &view.image,
                intrinsics: &view.camera.intrinsics,
                mask: view.mask.as_deref(),
                priors: Priors {
                    normal: view.prior_normal.as_ref(),
                    inv_depth: view.prior_inv_depth.as_ref(),
                },
                geometry: it > cfg.geometry_from_iteration(),
                log_scales: Some(&self.model.log_scales),
            },
        )
        .map_err(|source| TrainError::Loss {
            iteration: it,
            view: name(),
            source,
        })?;
        if !loss.terms.total.is_finite() {
            return Err(TrainError::NonFiniteLoss {
                iteration: it,
                view: name(),
                value: loss.terms.total,
            });
        }
        let mut grads: GaussianGrads = raster
            .backward(
                &self.model,
                &ctx,
                &OutputGrads {
                    rgb: Some(loss.grad_rgb),
                    alpha: None,
                    depth: loss.grad_depth,
                    normal: loss.grad_normal,
                },
            )
            .map_err(|source| TrainError::Raster {
                iteration: it,
                view: name(),
                source,
            })?;
        if let Some(g) = &loss.grad_log_scales {
            for (a, b) in grads.log_scales.iter_mut().zip(g) {
                *a += b;
            }
        }
        self.adam
            .step(
                &mut self.model,
                &GradRefs {
                    means: &grads.means,
                    log_scales: &grads.log_scales,
                    quats: &grads.quats,
                    opacity_logits: &grads.opacity_logits,
                    sh: &grads.sh,
                },
                &lr,
                Some(&self.frozen),
            )
            .map_err(|NonFinite { group, gaussian }| TrainError::NonFinite {
                iteration: it,
                view: name(),
                what: "gradient",
                group: group.name(),
                gaussian,
            })?;
        if let Some((group, gaussian)) = first_non_finite(&self.model) {
            return Err(TrainError::NonFinite {
                iteration: it,
                view: name(),
                what: "parameter after the update",
                group,
                gaussian,
            });
        }

        // Density control.
        let schedule = cfg.densify_schedule();
        let mut densified = None;
        let mut opacity_reset = false;
        if cfg.densify_enabled && schedule.gathering(it) {
            self.stats.add_view(
                &grads.means2d,
                &out.stats.radii,
                view.camera.intrinsics.width,
                view.camera.intrinsics.height,
            );
            if schedule.densify_at(it) {
                densified = Some(densify::densify_and_prune(
                    &mut self.model,
                    &mut self.adam,
                    &mut self.stats,
                    Some(&mut self.frozen),
                    &cfg.densify,
                    self.extent as f32,
                    schedule.prune_big(it),
                    &mut self.rng,
                ));
            }
            if schedule.reset_at(it) {
                densify::reset_opacity(
                    &mut self.model,
                    &mut self.adam,
                    Some(&self.frozen),
                    cfg.opacity_reset_value,
                );
                opacity_reset = true;
            }
        }

        // Pruning hook.
        let mut pruned = None;
        if cfg.prune.iterations(cfg.iterations).contains(&it) {
            let visibility = self.visibility(raster, views, it)?;
            let mut keep = pruner.keep(&self.model, &visibility);
            for (k, &f) in keep.iter_mut().zip(&self.frozen) {
                *k |= f;
            }
            pruned = Some(densify::remove(
                &mut self.model,
                &mut self.adam,
                &mut self.stats,
                Some(&mut self.frozen),
                &keep,
            ));
        }

        self.iteration = it;
        if it.is_multiple_of(cfg.curve_every.max(1)) || it == cfg.iterations {
            // Shapes were checked by the loss; 1e-12 keeps JSON finite.
            let mse = crate::metrics::psnr::mse(&out.rgb, &view.image).unwrap_or(1.0);
            self.curve.push(CurvePoint {
                iteration: it,
                gaussians: self.model.len(),
                terms: loss.terms,
                psnr: crate::metrics::psnr::psnr_from_mse(mse.max(1e-12)),
            });
        }
        Ok(StepReport {
            iteration: it,
            view: vi,
            terms: loss.terms,
            active: loss.active,
            gaussians: self.model.len(),
            densified,
            opacity_reset,
            pruned,
        })
    }

    /// Per-Gaussian hits and `Σ αT` over all training views (forward only),
    /// what pruning scorers read.
    pub fn visibility<R: Rasterizer>(
        &self,
        raster: &R,
        views: &[TrainView],
        it: u64,
    ) -> Result<Visibility, TrainError> {
        let options = self.render_options(it);
        let cameras: Vec<&Camera> = views.iter().map(|v| &v.camera).collect();
        crate::sagp::visibility::accumulate(raster, &self.model, &cameras, &options, |_, _| {})
            .map_err(|e| TrainError::Raster {
                iteration: it,
                view: views[e.index].name.clone(),
                source: e.source,
            })
    }

    /// The Gaussians this run owns (all but the frozen ones).
    pub fn owned_model(&self) -> Gaussians {
        let idx: Vec<usize> = (0..self.model.len()).filter(|&i| !self.frozen[i]).collect();
        self.model.select(&idx)
    }

    /// The complete state as bytes. `inputs` identifies the data the run
    /// trains on (e.g. input artifact hashes) and is checked on resume.
    pub fn checkpoint(&self, inputs: &str) -> Vec<u8> {
        let meta = Meta {
            config: self.config.clone(),
            inputs: inputs.to_string(),
            extent: self.extent,
            iteration: self.iteration,
            sh_degree: self.model.sh_degree,
            adam_step: self.adam.step,
            rng_seed: self.rng.get_seed(),
            rng_stream: self.rng.get_stream(),
            rng_word_pos: split_u128(self.rng.get_word_pos()),
            curve: self.curve.clone(),
        };
        let m = &self.model;
        let a = &self.adam;
        let s = &self.stats;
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
        buffers.push(("frozen", Buffer::Bool(self.frozen.clone())));
        buffers.push(("view_stack", Buffer::U32(self.view_stack.clone())));
        checkpoint::encode(&meta, &buffers)
    }

    /// Rebuilds a run from [`Trainer::checkpoint`] bytes, refusing one taken
    /// with other parameters or inputs.
    pub fn resume(config: &TrainConfig, inputs: &str, bytes: &[u8]) -> Result<Trainer, TrainError> {
        let (meta, buffers): (Meta, _) = checkpoint::decode(bytes)?;
        if &meta.config != config {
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
        Ok(Trainer {
            config: meta.config,
            extent: meta.extent,
            iteration: meta.iteration,
            model,
            adam,
            stats: DensifyStats {
                grad_accum,
                denom,
                max_radii,
            },
            frozen,
            rng,
            view_stack,
            curve: meta.curve,
        })
    }
}

#[derive(Serialize, Deserialize)]
struct Meta {
    config: TrainConfig,
    inputs: String,
    extent: f64,
    iteration: u64,
    sh_degree: u32,
    adam_step: u64,
    rng_seed: [u8; 32],
    rng_stream: u64,
    rng_word_pos: [u64; 2],
    curve: Vec<CurvePoint>,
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
    use crate::raster::CpuRasterizer;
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
            trainer.step(&CpuRasterizer, views, &mut pruner).unwrap();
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
        assert_eq!(t.model.len(), t.adam.len());
        assert_eq!(t.model.len(), t.stats.len());
    }

    #[test]
    fn resumed_run_ends_with_the_same_bits() {
        let (views, start) = scene();
        let cfg = config(60);
        let mut straight = Trainer::new(cfg.clone(), start.clone(), None, 4.0);
        run(&mut straight, &views, 60);

        let mut first = Trainer::new(cfg.clone(), start, None, 4.0);
        run(&mut first, &views, 23);
        let bytes = first.checkpoint("inputs-v1");
        drop(first);
        let mut resumed = Trainer::resume(&cfg, "inputs-v1", &bytes).unwrap();
        run(&mut resumed, &views, 60);
        assert_eq!(resumed.model, straight.model);
        assert_eq!(resumed.adam, straight.adam);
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
        t.model.log_scales[3 * 5 + 1] = f32::NAN;
        let err = t.step(&CpuRasterizer, &views, &mut OpacityPruner { ratio: 0.0 });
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
        let frozen_now: Vec<usize> = (0..t.model.len()).filter(|&i| t.frozen[i]).collect();
        assert_eq!(t.model.select(&frozen_now), start.select(&kept));
        assert_eq!(t.owned_model().len(), t.model.len() - kept.len());
    }
}
