//! Spatially Adaptive Gaussian Pruning (paper §3.3, appendix C) and the
//! pruning baselines of the ablation.
//!
//! * [`grid`]: the voxel hash grid of side `ℓ = λ (V_scene/N)^{1/3}`;
//! * [`score`]: the SAGP score `S = φ·τ·w_v` and the `lightgaussian`,
//!   `lwp` and `opacity` baselines, from plain slices (model buffers and
//!   the rasteriser's per-Gaussian statistics);
//! * [`prune`]: keep masks by threshold or by fraction;
//! * [`hook`]: the trainer's pruning hook ([`crate::densify::PruneScorer`]);
//! * [`visibility`]: hit counts and `Σ α·T` summed over cameras with a
//!   rasteriser (what the hook and the stage score).
//!
//! [`score`](fn@score) dispatches on [`PruneMethod`]; the `urbangs-sagp`
//! stage and the trainer's pruning hook both go through it.

pub mod grid;
pub mod hook;
pub mod prune;
pub mod score;
pub mod visibility;

use serde::{Deserialize, Serialize};

use crate::densify::Visibility;
use crate::gaussians::Gaussians;

pub use prune::{PruneRule, keep_mask};
pub use score::{
    Components, GridSummary, LwpWeights, SagpParams, ScoreError, ScoreInputs, components,
    lightgaussian_scores, lwp_scores, opacity_scores, sagp_scores,
};

/// Which importance score ranks the Gaussians.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PruneMethod {
    Sagp,
    Lightgaussian,
    Lwp,
    Opacity,
}

crate::named_enum!(PruneMethod, "pruning method", {
    Sagp => "sagp",
    Lightgaussian => "lightgaussian",
    Lwp => "lwp",
    Opacity => "opacity",
});

/// Everything a scoring method may use.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MethodParams {
    pub sagp: SagpParams,
    pub lwp: LwpWeights,
    /// LightGaussian's volume exponent `β`.
    pub lightgaussian_beta: f64,
    /// LightGaussian's reference volume percentile.
    pub lightgaussian_ref_percentile: f64,
}

impl Default for MethodParams {
    fn default() -> Self {
        MethodParams {
            sagp: SagpParams::default(),
            lwp: LwpWeights::default(),
            lightgaussian_beta: 0.1,
            lightgaussian_ref_percentile: 0.9,
        }
    }
}

/// Scores of one method, with the grid summary where the method uses one.
#[derive(Clone, Debug)]
pub struct Scored {
    pub scores: Vec<f32>,
    pub grid: Option<GridSummary>,
}

/// Errors of [`score`](fn@score).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MethodError {
    #[error(transparent)]
    Score(#[from] ScoreError),
    #[error(
        "method 'lightgaussian' needs the per-Gaussian sum of α·T from the rasteriser, and none was given"
    )]
    MissingSignificance,
}

/// [`score`](fn@score) of `model` from the visibility accumulated over the
/// training views (what the stage and the trainer's hook score).
pub fn score_model(
    method: PruneMethod,
    model: &Gaussians,
    visibility: &Visibility,
    params: &MethodParams,
) -> Result<Scored, MethodError> {
    // Counts above 2^24 lose unit precision in f32; ratios do not care.
    let hits: Vec<f32> = visibility.hits.iter().map(|&h| h as f32).collect();
    let significance: Vec<f32> = visibility.significance.iter().map(|&s| s as f32).collect();
    let inputs = ScoreInputs {
        means: &model.means,
        log_scales: &model.log_scales,
        opacity_logits: &model.opacity_logits,
        hits: &hits,
    };
    score(method, &inputs, Some(&significance), params)
}

/// Scores every Gaussian with `method`. `significance` (Σ α·T per Gaussian)
/// is needed by `lightgaussian` only.
pub fn score(
    method: PruneMethod,
    inputs: &ScoreInputs,
    significance: Option<&[f32]>,
    params: &MethodParams,
) -> Result<Scored, MethodError> {
    Ok(match method {
        PruneMethod::Sagp => {
            let c = components(inputs, &params.sagp)?;
            Scored {
                scores: sagp_scores(&c),
                grid: Some(c.summary),
            }
        }
        PruneMethod::Lwp => {
            let c = components(inputs, &params.sagp)?;
            Scored {
                scores: lwp_scores(&c, params.lwp),
                grid: Some(c.summary),
            }
        }
        PruneMethod::Lightgaussian => {
            inputs.validate()?;
            let sig = significance.ok_or(MethodError::MissingSignificance)?;
            Scored {
                scores: lightgaussian_scores(
                    inputs.log_scales,
                    sig,
                    params.lightgaussian_beta,
                    params.lightgaussian_ref_percentile,
                )?,
                grid: None,
            }
        }
        PruneMethod::Opacity => {
            inputs.validate()?;
            Scored {
                scores: opacity_scores(inputs.opacity_logits),
                grid: None,
            }
        }
    })
}

/// Counts of `scores` in `bins` equal bins over `[lo, hi]` (values outside
/// are clamped into the end bins; non-finite values are skipped), for the
/// report's histogram.
pub fn histogram(scores: &[f32], bins: usize, lo: f32, hi: f32) -> Vec<u64> {
    let mut h = vec![0u64; bins.max(1)];
    let width = (hi - lo) / h.len() as f32;
    for &s in scores.iter().filter(|s| s.is_finite()) {
        let b = if width > 0.0 {
            ((s - lo) / width).floor().clamp(0.0, (h.len() - 1) as f32) as usize
        } else {
            0
        };
        h[b] += 1;
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lightgaussian_without_significance_is_a_clear_error() {
        let inputs = ScoreInputs {
            means: &[0.0; 3],
            log_scales: &[0.0; 3],
            opacity_logits: &[0.0],
            hits: &[1.0],
        };
        let e = score(
            PruneMethod::Lightgaussian,
            &inputs,
            None,
            &MethodParams::default(),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("sum of α·T"), "{e}");
        let ok = score(
            PruneMethod::Opacity,
            &inputs,
            None,
            &MethodParams::default(),
        )
        .unwrap();
        assert_eq!(ok.scores, vec![0.5]);
        assert_eq!("lwp".parse::<PruneMethod>().unwrap(), PruneMethod::Lwp);
    }

    #[test]
    fn histogram_clamps_and_skips_nan() {
        let h = histogram(&[0.0, 0.05, 0.5, 1.0, 2.0, f32::NAN], 10, 0.0, 1.0);
        assert_eq!(h.iter().sum::<u64>(), 5);
        assert_eq!(h[0], 2);
        assert_eq!(h[9], 2);
    }
}
