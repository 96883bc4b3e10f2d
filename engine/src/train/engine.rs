//! The step-level training engine: what the trainer drives.
//!
//! An engine owns the state of a run that lives per Gaussian — parameters,
//! Adam moments, densification statistics, the frozen mask — wherever it
//! computes (host memory for [`super::host::HostEngine`], device buffers
//! for a GPU engine), and exposes the few operations one 3DGS iteration and
//! its schedules need: a training step on one view (render, objective,
//! backward, Adam, statistics), densify-and-prune, opacity reset, the
//! visibility pruning scorers read, pruning by mask, and a download of the
//! whole state for checkpoints, evaluation and the artifact. Schedules,
//! view order, the RNG, logging and checkpoints are the trainer's, written
//! once above every engine.
//!
//! A steady-state step returns a handful of scalars ([`StepOutput`]); only
//! densification, pruning and downloads may move per-Gaussian data.

use std::borrow::Cow;

use rand_chacha::ChaCha8Rng;

use super::trainer::{TrainError, TrainView};
use crate::camera::Camera;
use crate::densify::{DensifyConfig, DensifyReport, DensifyStats, Visibility};
use crate::gaussians::Gaussians;
use crate::loss::objective::{ActiveTerms, LossConfig, LossTerms};
use crate::optim::{Adam, AdamConfig, LearningRates};
use crate::raster::RenderOptions;
use crate::sagp::visibility::VisibilityError;

/// The per-Gaussian state of a run in host memory: what checkpoints hold,
/// what engines start from and what [`TrainingEngine::state`] returns.
/// All four stay aligned (same Gaussians, same order).
#[derive(Clone, Debug, PartialEq)]
pub struct TrainState {
    pub model: Gaussians,
    pub adam: Adam,
    pub stats: DensifyStats,
    /// Gaussians that are rendered but not optimised (block refinement).
    pub frozen: Vec<bool>,
}

impl TrainState {
    /// Fresh state for `model` (zero moments and statistics); `frozen`
    /// defaults to nothing frozen.
    pub fn new(adam: AdamConfig, model: Gaussians, frozen: Option<Vec<bool>>) -> TrainState {
        let n = model.len();
        TrainState {
            adam: Adam::new(adam, &model),
            stats: DensifyStats::new(n),
            frozen: frozen.unwrap_or_else(|| vec![false; n]),
            model,
        }
    }

    /// The Gaussians the run owns (all but the frozen ones).
    pub fn owned_model(&self) -> Gaussians {
        let idx: Vec<usize> = (0..self.model.len()).filter(|&i| !self.frozen[i]).collect();
        self.model.select(&idx)
    }

    /// One 3DGS densify-and-prune step of this state on the host (frozen
    /// Gaussians kept as they are).
    pub fn densify_and_prune(
        &mut self,
        cfg: &DensifyConfig,
        extent: f32,
        prune_big: bool,
        rng: &mut ChaCha8Rng,
    ) -> DensifyReport {
        crate::densify::densify_and_prune(
            &mut self.model,
            &mut self.adam,
            &mut self.stats,
            Some(&mut self.frozen),
            cfg,
            extent,
            prune_big,
            rng,
        )
    }
}

/// Everything one training step needs besides the engine's own state; the
/// trainer decides all of it from its schedules.
#[derive(Clone, Debug)]
pub struct StepInput<'a> {
    /// 1-based iteration (for error messages).
    pub iteration: u64,
    /// Position of `view` in the run's view list: engines may cache a
    /// view's images under it.
    pub view_index: usize,
    pub view: &'a TrainView,
    /// Active SH degree and background.
    pub options: RenderOptions,
    pub rates: LearningRates,
    pub loss: LossConfig,
    /// Whether the geometry terms are on at this iteration.
    pub geometry: bool,
    /// Whether densification statistics are gathered at this iteration.
    pub gather: bool,
    /// Whether to report the PSNR of the rendering against the view.
    pub want_psnr: bool,
}

/// What a step reports: a few scalars.
#[derive(Clone, Copy, Debug)]
pub struct StepOutput {
    pub terms: LossTerms,
    pub active: ActiveTerms,
    /// PSNR (dB) of the rendering the loss saw, when asked for.
    pub psnr: Option<f64>,
    /// The step did one-off work (moved a view's images to the engine,
    /// made larger buffers), so its transfer is not that of a steady-state
    /// step.
    pub warm_up: bool,
}

/// A training engine (see the module documentation).
pub trait TrainingEngine {
    /// For logs and reports, e.g. `cpu`.
    fn describe(&self) -> String;

    /// Number of Gaussians.
    fn len(&self) -> usize;

    /// The model's stored SH degree.
    fn sh_degree(&self) -> u32;

    fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// One iteration on one view: render, objective, backward, reject
    /// non-finite gradients or updates (naming the group and Gaussian),
    /// Adam step (frozen Gaussians untouched), and, when `input.gather`,
    /// the densification statistics of this view.
    fn step(&mut self, input: &StepInput) -> Result<StepOutput, TrainError>;

    /// One 3DGS densify-and-prune step with the run's `rng`; statistics
    /// are reset afterwards.
    fn densify_and_prune(
        &mut self,
        cfg: &DensifyConfig,
        extent: f32,
        prune_big: bool,
        rng: &mut ChaCha8Rng,
    ) -> Result<DensifyReport, TrainError>;

    /// Clamps non-frozen opacities to at most `max_opacity` and forgets
    /// their Adam moments.
    fn reset_opacity(&mut self, max_opacity: f32) -> Result<(), TrainError>;

    /// Per-Gaussian hits and `Σ αT` summed over forward passes from
    /// `cameras` (what pruning scorers read).
    fn visibility(
        &mut self,
        cameras: &[&Camera],
        options: &RenderOptions,
    ) -> Result<Visibility, VisibilityError>;

    /// Removes the Gaussians whose `keep` flag is false (with their
    /// moments, statistics and frozen flags); returns how many went.
    fn prune(&mut self, keep: &[bool]) -> Result<usize, TrainError>;

    /// The whole state in host memory (borrowed where it lives there).
    fn state(&self) -> Result<Cow<'_, TrainState>, TrainError>;

    /// Bytes moved between host and device so far, both directions;
    /// `None` for an engine without a device.
    fn transferred_bytes(&self) -> Option<u64> {
        None
    }
}
