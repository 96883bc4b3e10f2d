//! The host training engine: the state in host memory, rendering through
//! any [`Rasterizer`], the objective, Adam and density control on the CPU.
//! With [`CpuRasterizer`](crate::raster::CpuRasterizer) it is the CPU
//! engine, the deterministic reference every other engine is tested
//! against; with a GPU rasteriser it renders on the device and reads the
//! images and gradients back every step.

use std::borrow::Cow;

use rand_chacha::ChaCha8Rng;

use super::engine::{StepInput, StepOutput, TrainState, TrainingEngine};
use super::trainer::{TrainError, first_non_finite};
use crate::camera::Camera;
use crate::densify::{self, DensifyConfig, DensifyReport, Visibility};
use crate::loss::objective::{self, LossInputs, Priors};
use crate::optim::GradRefs;
use crate::optim::adam::NonFinite;
use crate::raster::{GaussianGrads, OutputGrads, Rasterizer, RenderOptions};
use crate::sagp::visibility::{VisibilityError, accumulate};

/// See the module documentation.
pub struct HostEngine<R> {
    raster: R,
    label: String,
    pub state: TrainState,
}

impl<R: Rasterizer> HostEngine<R> {
    /// `label` names the engine in logs (e.g. `cpu`).
    pub fn new(raster: R, label: impl Into<String>, state: TrainState) -> HostEngine<R> {
        HostEngine {
            raster,
            label: label.into(),
            state,
        }
    }

    pub fn raster(&self) -> &R {
        &self.raster
    }
}

impl<R: Rasterizer> TrainingEngine for HostEngine<R> {
    fn describe(&self) -> String {
        self.label.clone()
    }

    fn len(&self) -> usize {
        self.state.model.len()
    }

    fn sh_degree(&self) -> u32 {
        self.state.model.sh_degree
    }

    fn step(&mut self, input: &StepInput) -> Result<StepOutput, TrainError> {
        let it = input.iteration;
        let view = input.view;
        let name = || view.name.clone();
        let s = &mut self.state;
        let (out, ctx) = self
            .raster
            .forward(&s.model, &view.camera, &input.options)
            .map_err(|source| TrainError::Raster {
                iteration: it,
                view: name(),
                source,
            })?;
        let loss = objective::evaluate(
            &input.loss,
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
                geometry: input.geometry,
                log_scales: Some(&s.model.log_scales),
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
        let mut grads: GaussianGrads = self
            .raster
            .backward(
                &s.model,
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
        s.adam
            .step(
                &mut s.model,
                &GradRefs {
                    means: &grads.means,
                    log_scales: &grads.log_scales,
                    quats: &grads.quats,
                    opacity_logits: &grads.opacity_logits,
                    sh: &grads.sh,
                },
                &input.rates,
                Some(&s.frozen),
            )
            .map_err(|NonFinite { group, gaussian }| TrainError::NonFinite {
                iteration: it,
                view: name(),
                what: "gradient",
                group: group.name(),
                gaussian,
            })?;
        if let Some((group, gaussian)) = first_non_finite(&s.model) {
            return Err(TrainError::NonFinite {
                iteration: it,
                view: name(),
                what: "parameter after the update",
                group,
                gaussian,
            });
        }
        if input.gather {
            s.stats.add_view(
                &grads.means2d,
                &out.stats.radii,
                view.camera.intrinsics.width,
                view.camera.intrinsics.height,
            );
        }
        let psnr = input.want_psnr.then(|| {
            // Shapes were checked by the loss; 1e-12 keeps JSON finite.
            let mse = crate::metrics::psnr::mse(&out.rgb, &view.image).unwrap_or(1.0);
            crate::metrics::psnr::psnr_from_mse(mse.max(1e-12))
        });
        Ok(StepOutput {
            terms: loss.terms,
            active: loss.active,
            psnr,
            warm_up: false,
        })
    }

    fn densify_and_prune(
        &mut self,
        cfg: &DensifyConfig,
        extent: f32,
        prune_big: bool,
        rng: &mut ChaCha8Rng,
    ) -> Result<DensifyReport, TrainError> {
        Ok(self.state.densify_and_prune(cfg, extent, prune_big, rng))
    }

    fn reset_opacity(&mut self, max_opacity: f32) -> Result<(), TrainError> {
        let s = &mut self.state;
        densify::reset_opacity(&mut s.model, &mut s.adam, Some(&s.frozen), max_opacity);
        Ok(())
    }

    fn visibility(
        &mut self,
        cameras: &[&Camera],
        options: &RenderOptions,
    ) -> Result<Visibility, VisibilityError> {
        accumulate(&self.raster, &self.state.model, cameras, options, |_, _| {})
    }

    fn prune(&mut self, keep: &[bool]) -> Result<usize, TrainError> {
        let s = &mut self.state;
        Ok(densify::remove(
            &mut s.model,
            &mut s.adam,
            &mut s.stats,
            Some(&mut s.frozen),
            keep,
        ))
    }

    fn state(&self) -> Result<Cow<'_, TrainState>, TrainError> {
        Ok(Cow::Borrowed(&self.state))
    }
}
