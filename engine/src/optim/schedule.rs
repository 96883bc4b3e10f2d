//! Learning-rate and SH-degree schedules, with the defaults users know from
//! 3DGS (and CityGaussian, which keeps them): the position rate decays
//! exponentially from 1.6e-4 to 1.6e-6 times the scene extent over the run,
//! the others are constant (SH DC 2.5e-3, SH rest /20, opacity 0.05,
//! scaling 5e-3, rotation 1e-3), and the active SH degree rises by one every
//! 1000 iterations.

use serde::{Deserialize, Serialize};

/// 3DGS's `get_expon_lr_func`: log-linear interpolation from `init` to
/// `final_` over `max_steps`, with an optional sine-eased warm-up that
/// starts at `delay_mult · rate`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExpDecay {
    pub init: f64,
    pub final_: f64,
    pub max_steps: u64,
    pub delay_steps: u64,
    pub delay_mult: f64,
}

impl ExpDecay {
    pub fn at(&self, step: u64) -> f64 {
        if self.init == 0.0 && self.final_ == 0.0 {
            return 0.0;
        }
        let delay = if self.delay_steps > 0 {
            let t = (step as f64 / self.delay_steps as f64).clamp(0.0, 1.0);
            self.delay_mult + (1.0 - self.delay_mult) * (0.5 * std::f64::consts::PI * t).sin()
        } else {
            1.0
        };
        let t = (step as f64 / self.max_steps.max(1) as f64).clamp(0.0, 1.0);
        delay * (self.init.ln() * (1.0 - t) + self.final_.ln() * t).exp()
    }
}

/// Learning rates of the parameter groups at one iteration.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LearningRates {
    pub means: f32,
    pub log_scales: f32,
    pub quats: f32,
    pub opacity: f32,
    pub sh_dc: f32,
    pub sh_rest: f32,
}

/// The optimiser's parameters (3DGS's values; all exposed as stage params).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, clap::Args)]
pub struct OptimConfig {
    /// Position learning rate at the first iteration, times the scene extent
    #[arg(long, default_value_t = 1.6e-4)]
    pub position_lr_init: f64,
    /// Position learning rate at the last iteration, times the scene extent
    #[arg(long, default_value_t = 1.6e-6)]
    pub position_lr_final: f64,
    /// Warm-up of the position rate: it starts at this fraction of the schedule's value
    #[arg(long, default_value_t = 0.01)]
    pub position_lr_delay_mult: f64,
    /// Learning rate of the SH DC (base colour) coefficients
    #[arg(long, default_value_t = 2.5e-3)]
    pub sh_dc_lr: f64,
    /// SH rest rate = sh_dc_lr / this
    #[arg(long, default_value_t = 20.0)]
    pub sh_rest_divisor: f64,
    /// Learning rate of the opacity logits
    #[arg(long, default_value_t = 0.05)]
    pub opacity_lr: f64,
    /// Learning rate of the log-scales
    #[arg(long, default_value_t = 5e-3)]
    pub scaling_lr: f64,
    /// Learning rate of the quaternions
    #[arg(long, default_value_t = 1e-3)]
    pub rotation_lr: f64,
    /// Active SH degree rises by one every this many iterations
    #[arg(long, default_value_t = 1000)]
    pub sh_degree_interval: u64,
}

impl Default for OptimConfig {
    fn default() -> OptimConfig {
        crate::config::defaults()
    }
}

impl OptimConfig {
    /// Rates at `iteration` (0-based) of a run of `total` iterations in a
    /// scene of spatial extent `extent` (3DGS: 1.1 × the largest camera
    /// distance from the cameras' centroid).
    pub fn rates(&self, iteration: u64, total: u64, extent: f64) -> LearningRates {
        let position = ExpDecay {
            init: self.position_lr_init * extent,
            final_: self.position_lr_final * extent,
            max_steps: total,
            delay_steps: 0,
            delay_mult: self.position_lr_delay_mult,
        };
        LearningRates {
            means: position.at(iteration) as f32,
            log_scales: self.scaling_lr as f32,
            quats: self.rotation_lr as f32,
            opacity: self.opacity_lr as f32,
            sh_dc: self.sh_dc_lr as f32,
            sh_rest: (self.sh_dc_lr / self.sh_rest_divisor) as f32,
        }
    }

    /// Active SH degree at `iteration`, up to the model's `max_degree`.
    pub fn sh_degree(&self, iteration: u64, max_degree: u32) -> u32 {
        let steps = iteration / self.sh_degree_interval.max(1);
        steps.min(max_degree as u64) as u32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn position_rate_decays_from_init_to_final_times_extent() {
        let cfg = OptimConfig::default();
        let r0 = cfg.rates(0, 30_000, 10.0);
        let r_end = cfg.rates(30_000, 30_000, 10.0);
        let r_mid = cfg.rates(15_000, 30_000, 10.0);
        assert!((r0.means - 1.6e-3).abs() < 1e-9);
        assert!((r_end.means - 1.6e-5).abs() < 1e-10);
        // Log-linear: the midpoint is the geometric mean.
        assert!((r_mid.means as f64 - (1.6e-3f64 * 1.6e-5).sqrt()).abs() < 1e-9);
        assert!((r0.sh_rest - 2.5e-3 / 20.0).abs() < 1e-10);
        assert_eq!(r0.opacity, 0.05);
    }

    #[test]
    fn delay_warms_up_from_the_multiplier() {
        let d = ExpDecay {
            init: 1.0,
            final_: 1.0,
            max_steps: 100,
            delay_steps: 10,
            delay_mult: 0.01,
        };
        assert!((d.at(0) - 0.01).abs() < 1e-12);
        assert!((d.at(10) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn sh_degree_rises_every_interval_up_to_the_model_degree() {
        let cfg = OptimConfig::default();
        assert_eq!(cfg.sh_degree(0, 3), 0);
        assert_eq!(cfg.sh_degree(999, 3), 0);
        assert_eq!(cfg.sh_degree(1000, 3), 1);
        assert_eq!(cfg.sh_degree(10_000, 3), 3);
        assert_eq!(cfg.sh_degree(10_000, 1), 1);
    }
}
