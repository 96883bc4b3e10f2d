//! Adam over the parameter groups of a [`Gaussians`] model, one moment pair
//! per parameter value, laid out exactly like the model's buffers so
//! densification can add and remove Gaussians together with their state.
//!
//! The update is PyTorch's `torch.optim.Adam` (what 3DGS uses), with one
//! learning rate per group: `m ← β1 m + (1−β1) g`, `v ← β2 v + (1−β2) g²`,
//! `p ← p − lr/(1−β1ᵗ) · m / (√v/√(1−β2ᵗ) + ε)`. It is dense: every
//! Gaussian's moments decay every step, even without gradient, as in 3DGS.
//! The SH buffer holds two groups — the DC coefficient (the first three
//! values of each Gaussian's `[k][rgb]` block) and the rest — which differ
//! only in their learning rate.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::schedule::LearningRates;
use crate::gaussians::Gaussians;

/// A parameter group: one learning rate, named in errors and logs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Group {
    Means,
    LogScales,
    Quats,
    Opacity,
    ShDc,
    ShRest,
}

impl Group {
    pub const ALL: [Group; 6] = [
        Group::Means,
        Group::LogScales,
        Group::Quats,
        Group::Opacity,
        Group::ShDc,
        Group::ShRest,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Group::Means => "means",
            Group::LogScales => "log_scales",
            Group::Quats => "quats",
            Group::Opacity => "opacity_logits",
            Group::ShDc => "sh_dc",
            Group::ShRest => "sh_rest",
        }
    }
}

/// Adam's constants (3DGS's values).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, clap::Args)]
pub struct AdamConfig {
    /// Adam's β1 (first-moment decay)
    #[arg(long = "adam-beta1", id = "adam_beta1", default_value_t = 0.9)]
    #[serde(rename = "adam_beta1")]
    pub beta1: f32,
    /// Adam's β2 (second-moment decay)
    #[arg(long = "adam-beta2", id = "adam_beta2", default_value_t = 0.999)]
    #[serde(rename = "adam_beta2")]
    pub beta2: f32,
    /// Adam's ε
    #[arg(long = "adam-eps", id = "adam_eps", default_value_t = 1e-15)]
    #[serde(rename = "adam_eps")]
    pub eps: f32,
}

impl Default for AdamConfig {
    fn default() -> AdamConfig {
        crate::config::defaults()
    }
}

/// Gradients in the layout of [`Gaussians`] (borrowed from whatever
/// computed them).
#[derive(Clone, Copy, Debug)]
pub struct GradRefs<'a> {
    pub means: &'a [f32],
    pub log_scales: &'a [f32],
    pub quats: &'a [f32],
    pub opacity_logits: &'a [f32],
    pub sh: &'a [f32],
}

/// First and second moments of one buffer.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Moments {
    pub m: Vec<f32>,
    pub v: Vec<f32>,
}

impl Moments {
    fn zeros(len: usize) -> Moments {
        Moments {
            m: vec![0.0; len],
            v: vec![0.0; len],
        }
    }

    fn retain(&mut self, width: usize, keep: &[bool]) {
        crate::gaussians::retain_chunks(&mut self.m, width, keep);
        crate::gaussians::retain_chunks(&mut self.v, width, keep);
    }

    fn append_zeros(&mut self, len: usize) {
        self.m.resize(self.m.len() + len, 0.0);
        self.v.resize(self.v.len() + len, 0.0);
    }
}

/// Adam's state for one model: the step count and per-buffer moments.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Adam {
    pub config: AdamConfig,
    /// Steps taken (bias correction uses it; shared by all groups since they
    /// all step every iteration).
    pub step: u64,
    /// SH values per Gaussian (`3·K`).
    pub sh_width: usize,
    pub means: Moments,
    pub log_scales: Moments,
    pub quats: Moments,
    pub opacity_logits: Moments,
    pub sh: Moments,
}

/// A gradient or update that is not finite, located for the error message.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NonFinite {
    pub group: Group,
    pub gaussian: usize,
}

impl Adam {
    /// Fresh state (zero moments) for `model`.
    pub fn new(config: AdamConfig, model: &Gaussians) -> Adam {
        let n = model.len();
        Adam {
            config,
            step: 0,
            sh_width: model.coeffs() * 3,
            means: Moments::zeros(3 * n),
            log_scales: Moments::zeros(3 * n),
            quats: Moments::zeros(4 * n),
            opacity_logits: Moments::zeros(n),
            sh: Moments::zeros(model.sh.len()),
        }
    }

    /// Number of Gaussians the state is for.
    pub fn len(&self) -> usize {
        self.opacity_logits.m.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// One Adam step on every group. Gaussians with `frozen[i]` set are
    /// neither moved nor have their moments touched (block refinement keeps
    /// out-of-block Gaussians fixed). Gradients must be finite; the first
    /// non-finite one is reported (and nothing is updated).
    pub fn step(
        &mut self,
        model: &mut Gaussians,
        grads: &GradRefs,
        lr: &LearningRates,
        frozen: Option<&[bool]>,
    ) -> Result<(), NonFinite> {
        let n = model.len();
        assert_eq!(self.len(), n, "optimiser state does not match the model");
        assert_eq!(grads.means.len(), 3 * n, "means gradient size");
        assert_eq!(grads.log_scales.len(), 3 * n, "log_scales gradient size");
        assert_eq!(grads.quats.len(), 4 * n, "quats gradient size");
        assert_eq!(grads.opacity_logits.len(), n, "opacity gradient size");
        assert_eq!(grads.sh.len(), model.sh.len(), "sh gradient size");
        if let Some(f) = frozen {
            assert_eq!(f.len(), n, "frozen mask size");
        }
        let sw = self.sh_width;
        for (group, buf, width) in [
            (Group::Means, grads.means, 3),
            (Group::LogScales, grads.log_scales, 3),
            (Group::Quats, grads.quats, 4),
            (Group::Opacity, grads.opacity_logits, 1),
        ] {
            if let Some(i) = buf.iter().position(|g| !g.is_finite()) {
                return Err(NonFinite {
                    group,
                    gaussian: i / width,
                });
            }
        }
        if let Some(i) = grads.sh.iter().position(|g| !g.is_finite()) {
            let group = if i % sw < 3 {
                Group::ShDc
            } else {
                Group::ShRest
            };
            return Err(NonFinite {
                group,
                gaussian: i / sw,
            });
        }

        self.step += 1;
        let c = self.config;
        let bc1 = 1.0 - (c.beta1 as f64).powi(self.step as i32);
        let bc2 = 1.0 - (c.beta2 as f64).powi(self.step as i32);
        let k = Coeffs {
            beta1: c.beta1,
            beta2: c.beta2,
            eps: c.eps,
            inv_bc1: (1.0 / bc1) as f32,
            inv_sqrt_bc2: (1.0 / bc2.sqrt()) as f32,
        };
        let sh_rates: Vec<f32> = (0..sw)
            .map(|slot| if slot < 3 { lr.sh_dc } else { lr.sh_rest })
            .collect();
        update(
            &mut model.means,
            &mut self.means,
            grads.means,
            &[lr.means; 3],
            frozen,
            &k,
        );
        update(
            &mut model.log_scales,
            &mut self.log_scales,
            grads.log_scales,
            &[lr.log_scales; 3],
            frozen,
            &k,
        );
        update(
            &mut model.quats,
            &mut self.quats,
            grads.quats,
            &[lr.quats; 4],
            frozen,
            &k,
        );
        update(
            &mut model.opacity_logits,
            &mut self.opacity_logits,
            grads.opacity_logits,
            &[lr.opacity; 1],
            frozen,
            &k,
        );
        update(&mut model.sh, &mut self.sh, grads.sh, &sh_rates, frozen, &k);
        Ok(())
    }

    /// Keeps the state of the Gaussians whose `keep` flag is set (the same
    /// call as [`Gaussians::retain`], so model and state stay aligned).
    pub fn retain(&mut self, keep: &[bool]) {
        assert_eq!(keep.len(), self.len(), "keep mask size");
        self.means.retain(3, keep);
        self.log_scales.retain(3, keep);
        self.quats.retain(4, keep);
        self.opacity_logits.retain(1, keep);
        self.sh.retain(self.sh_width, keep);
    }

    /// Zero state for `count` Gaussians appended to the model (3DGS gives new
    /// Gaussians fresh moments).
    pub fn append_zeros(&mut self, count: usize) {
        self.means.append_zeros(3 * count);
        self.log_scales.append_zeros(3 * count);
        self.quats.append_zeros(4 * count);
        self.opacity_logits.append_zeros(count);
        self.sh.append_zeros(self.sh_width * count);
    }

    /// Forgets the opacity moments (3DGS does this when it resets opacities,
    /// so the old momentum does not undo the reset).
    pub fn reset_opacity(&mut self) {
        self.opacity_logits.m.fill(0.0);
        self.opacity_logits.v.fill(0.0);
    }
}

struct Coeffs {
    beta1: f32,
    beta2: f32,
    eps: f32,
    inv_bc1: f32,
    inv_sqrt_bc2: f32,
}

/// Gaussians per parallel task: one task per Gaussian would drown the
/// update in scheduling overhead.
const UPDATE_BLOCK: usize = 1024;

/// Adam on one buffer of `lr.len()` values per Gaussian; `lr[slot]` is the
/// learning rate of a slot within a Gaussian's block.
fn update(
    params: &mut [f32],
    state: &mut Moments,
    grads: &[f32],
    lr: &[f32],
    frozen: Option<&[bool]>,
    k: &Coeffs,
) {
    let width = lr.len();
    if width == 0 {
        return;
    }
    let block = width * UPDATE_BLOCK;
    params
        .par_chunks_mut(block)
        .zip(state.m.par_chunks_mut(block))
        .zip(state.v.par_chunks_mut(block))
        .zip(grads.par_chunks(block))
        .enumerate()
        .for_each(|(b, (((p, m), v), g))| {
            let gaussians = p
                .chunks_exact_mut(width)
                .zip(m.chunks_exact_mut(width))
                .zip(v.chunks_exact_mut(width))
                .zip(g.chunks_exact(width));
            for (j, (((p, m), v), g)) in gaussians.enumerate() {
                if frozen.is_some_and(|f| f[b * UPDATE_BLOCK + j]) {
                    continue;
                }
                for s in 0..width {
                    m[s] = k.beta1 * m[s] + (1.0 - k.beta1) * g[s];
                    v[s] = k.beta2 * v[s] + (1.0 - k.beta2) * g[s] * g[s];
                    let denom = v[s].sqrt() * k.inv_sqrt_bc2 + k.eps;
                    p[s] -= lr[s] * k.inv_bc1 * m[s] / denom;
                }
            }
        });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model(n: usize, degree: u32) -> Gaussians {
        let mut g = Gaussians::empty(degree);
        let k3 = g.coeffs() * 3;
        for i in 0..n {
            let f = i as f32;
            g.push(
                [f, 0.0, 0.0],
                [0.0; 3],
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                &vec![f; k3],
            );
        }
        g
    }

    fn lrs(x: f32) -> LearningRates {
        LearningRates {
            means: x,
            log_scales: x,
            quats: x,
            opacity: x,
            sh_dc: x,
            sh_rest: x / 20.0,
        }
    }

    #[test]
    fn minimises_a_quadratic_like_torch_adam() {
        // One scalar parameter, f(p) = (p − 3)², lr 0.1: reference values
        // from the update rule written out by hand in f64.
        let mut g = model(1, 0);
        g.opacity_logits[0] = 0.0;
        let mut adam = Adam::new(AdamConfig::default(), &g);
        let (mut m, mut v, mut p) = (0f64, 0f64, 0f64);
        for t in 1..=200 {
            let grad = 2.0 * (g.opacity_logits[0] - 3.0);
            let zeros3 = [0.0f32; 3];
            let zeros4 = [0.0f32; 4];
            adam.step(
                &mut g,
                &GradRefs {
                    means: &zeros3,
                    log_scales: &zeros3,
                    quats: &zeros4,
                    opacity_logits: &[grad],
                    sh: &zeros3,
                },
                &lrs(0.1),
                None,
            )
            .unwrap();
            let gr = 2.0 * (p - 3.0);
            m = 0.9 * m + 0.1 * gr;
            v = 0.999 * v + 0.001 * gr * gr;
            let mh = m / (1.0 - 0.9f64.powi(t));
            let vh = v / (1.0 - 0.999f64.powi(t));
            p -= 0.1 * mh / (vh.sqrt() + 1e-15);
            assert!((g.opacity_logits[0] as f64 - p).abs() < 1e-4, "step {t}");
        }
        assert!((g.opacity_logits[0] - 3.0).abs() < 0.05);
    }

    #[test]
    fn sh_dc_and_rest_use_their_own_rates_and_frozen_gaussians_stay() {
        let mut g = model(2, 1);
        let mut adam = Adam::new(AdamConfig::default(), &g);
        let ones = |n: usize| vec![1.0f32; n];
        let before = g.clone();
        let (m, s, q, o, sh) = (ones(6), ones(6), ones(8), ones(2), ones(g.sh.len()));
        adam.step(
            &mut g,
            &GradRefs {
                means: &m,
                log_scales: &s,
                quats: &q,
                opacity_logits: &o,
                sh: &sh,
            },
            &lrs(0.01),
            Some(&[false, true]),
        )
        .unwrap();
        // First Adam step moves every value by exactly lr (sign of grad).
        assert!((g.sh[0] - (before.sh[0] - 0.01)).abs() < 1e-7);
        assert!((g.sh[3] - (before.sh[3] - 0.0005)).abs() < 1e-7);
        assert!((g.means[0] - (before.means[0] - 0.01)).abs() < 1e-7);
        // The frozen Gaussian and its moments are untouched.
        assert_eq!(g.means[3..6], before.means[3..6]);
        assert_eq!(g.sh[12..24], before.sh[12..24]);
        assert!(adam.means.m[3..6].iter().all(|&x| x == 0.0));
    }

    #[test]
    fn state_follows_retain_and_append_and_non_finite_is_located() {
        let mut g = model(3, 0);
        let mut adam = Adam::new(AdamConfig::default(), &g);
        adam.means.m = vec![0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 2.0, 2.0, 2.0];
        adam.retain(&[true, false, true]);
        g.retain(&[true, false, true]);
        assert_eq!(adam.means.m, vec![0.0, 0.0, 0.0, 2.0, 2.0, 2.0]);
        adam.append_zeros(2);
        assert_eq!(adam.len(), 4);
        assert_eq!(adam.sh.m.len(), 12);
        let mut g = model(4, 0);
        let z = |n| vec![0.0f32; n];
        let mut bad_sh = z(12);
        bad_sh[7] = f32::NAN;
        let err = adam
            .step(
                &mut g,
                &GradRefs {
                    means: &z(12),
                    log_scales: &z(12),
                    quats: &z(16),
                    opacity_logits: &z(4),
                    sh: &bad_sh,
                },
                &lrs(0.01),
                None,
            )
            .unwrap_err();
        assert_eq!(
            err,
            NonFinite {
                group: Group::ShDc,
                gaussian: 2
            }
        );
        assert_eq!(adam.step, 0, "a rejected step changes nothing");
    }
}
