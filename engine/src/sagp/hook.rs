//! SAGP (and the baselines) as the trainer's in-training pruning hook:
//! [`ScorePruner`] implements [`PruneScorer`] over the visibility the
//! trainer accumulates between pruning steps.

use serde::{Deserialize, Serialize};

use super::{MethodParams, PruneMethod, PruneRule, keep_mask, score_model};
use crate::densify::{PruneScorer, Visibility};
use crate::gaussians::Gaussians;

/// Scores with `method` and prunes by `rule` at every scheduled step.
#[derive(Clone, Debug)]
pub struct ScorePruner {
    pub method: PruneMethod,
    pub params: MethodParams,
    pub rule: PruneRule,
    /// The error of the last step, if scoring failed (non-finite model
    /// values or statistics of the wrong length): that step then keeps
    /// every Gaussian rather than pruning on garbage, and the trainer can
    /// report it.
    pub last_error: Option<String>,
}

/// The trainer's pruning hook as stage parameters (when it runs is the
/// trainer's `prune_at`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, clap::Args)]
pub struct HookOptions {
    /// Scorer of the pruning hook: sagp, lightgaussian, lwp or opacity
    #[arg(long, value_enum, default_value_t = PruneMethod::Opacity)]
    pub prune_method: PruneMethod,
    /// Fraction of Gaussians each pruning hook removes
    #[arg(long, default_value_t = 0.1)]
    pub prune_fraction: f64,
}

impl Default for HookOptions {
    fn default() -> HookOptions {
        crate::config::defaults()
    }
}

impl HookOptions {
    /// The pruner these options describe.
    pub fn pruner(&self) -> ScorePruner {
        ScorePruner::new(self.prune_method, PruneRule::Fraction(self.prune_fraction))
    }
}

impl ScorePruner {
    pub fn new(method: PruneMethod, rule: PruneRule) -> ScorePruner {
        ScorePruner {
            method,
            params: MethodParams::default(),
            rule,
            last_error: None,
        }
    }
}

impl PruneScorer for ScorePruner {
    fn name(&self) -> &str {
        self.method.name()
    }

    fn keep(&mut self, model: &Gaussians, visibility: &Visibility) -> Vec<bool> {
        match score_model(self.method, model, visibility, &self.params) {
            Ok(s) => {
                self.last_error = None;
                keep_mask(&s.scores, &model.means, self.rule)
            }
            Err(e) => {
                self.last_error = Some(e.to_string());
                vec![true; model.len()]
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hook_prunes_the_unseen_and_survives_bad_statistics() {
        let mut g = Gaussians::empty(0);
        for i in 0..20 {
            g.push(
                [i as f32 * 0.1, 0.0, 0.0],
                [-2.0; 3],
                [1.0, 0.0, 0.0, 0.0],
                1.0,
                &[0.0; 3],
            );
        }
        let mut vis = Visibility {
            hits: vec![50; 20],
            significance: vec![1.0; 20],
        };
        vis.hits[7] = 0;
        let mut p = ScorePruner::new(PruneMethod::Sagp, PruneRule::Fraction(0.05));
        let keep = p.keep(&g, &vis);
        assert_eq!(keep.iter().filter(|k| !**k).count(), 1);
        assert!(!keep[7]);
        assert_eq!(p.name(), "sagp");
        vis.hits.pop();
        let keep = p.keep(&g, &vis);
        assert!(keep.iter().all(|k| *k));
        assert!(
            p.last_error
                .as_deref()
                .unwrap()
                .contains("hits has 19 values")
        );
    }
}
