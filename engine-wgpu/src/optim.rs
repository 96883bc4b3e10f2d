//! The optimiser half of a device training step (`adam.wgsl`): the
//! flattening term, non-finite checks, Adam with per-group learning rates,
//! the densification statistics and the opacity reset, on a
//! [`DeviceModel`]'s buffers with bind groups made once per model.

use urbangs_engine::optim::LearningRates;
use urbangs_engine::optim::adam::Group;

use crate::device::GpuDevice;
use crate::kernels::{B, Kernel};
use crate::link::{Link, Uniform};
use crate::loss::Reducer;
use crate::model::{DeviceModel, FLAG_WORDS};

pub(crate) struct OptimKernels {
    flatten: Kernel,
    check_grads: Kernel,
    adam_step: Kernel,
    check_params: Kernel,
    reset_opacity: Kernel,
}

impl OptimKernels {
    pub fn new(dev: &GpuDevice) -> OptimKernels {
        use B::*;
        let src = include_str!("shaders/adam.wgsl");
        let binds = [
            Uniform, Write, Write, Write, Write, Read, Read, Write, Write, Write, Read, Read,
        ];
        let k = |entry| Kernel::new(dev, src, entry, &binds);
        OptimKernels {
            flatten: k("flatten"),
            check_grads: k("check_grads"),
            adam_step: k("adam_step"),
            check_params: k("check_params"),
            reset_opacity: k("reset_opacity"),
        }
    }
}

/// `AdamParams` of adam.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    cfg: [u32; 4],
    lr: [f32; 4],
    lr_sh: [f32; 4],
    adam: [f32; 4],
    misc: [f32; 4],
    reset: [f32; 4],
}

/// What one optimiser step needs besides the model.
#[derive(Clone, Copy, Debug)]
pub(crate) struct OptimStep {
    pub rates: LearningRates,
    /// Weight of the flattening term when it runs.
    pub flatten: Option<f32>,
    /// Gather densification statistics of a `width × height` view.
    pub gather: bool,
    pub width: u32,
    pub height: u32,
}

/// A non-finite value the checks found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Bad {
    /// In the gradient (else in a parameter after the update).
    pub gradient: bool,
    pub group: Group,
    pub gaussian: usize,
}

/// Decodes the flag words (adam.wgsl's `flags`) in the CPU engine's order:
/// gradients before parameters, groups in buffer order.
pub(crate) fn first_bad(flags: &[u32], k3: usize) -> Option<Bad> {
    for (base, gradient) in [(0, true), (5, false)] {
        for (slot, group) in [Group::Means, Group::LogScales, Group::Quats, Group::Opacity]
            .into_iter()
            .enumerate()
        {
            if flags[base + slot] != 0 {
                let gaussian = (u32::MAX - flags[base + slot]) as usize;
                return Some(Bad {
                    gradient,
                    group,
                    gaussian,
                });
            }
        }
        if flags[base + 4] != 0 {
            let pos = (u32::MAX - flags[base + 4]) as usize;
            let group = if pos % k3 < 3 {
                Group::ShDc
            } else {
                Group::ShRest
            };
            return Some(Bad {
                gradient,
                group,
                gaussian: pos / k3,
            });
        }
    }
    None
}

pub(crate) struct DeviceOptim {
    uniform: Uniform,
    bg: wgpu::BindGroup,
    flat: Reducer,
}

impl DeviceOptim {
    /// Bound to `model`, the forward pass's `radii` and the loss's column
    /// sums (a non-finite sum stops the update).
    pub fn new(
        dev: &GpuDevice,
        k: &OptimKernels,
        reduce: &Kernel,
        model: &DeviceModel,
        radii: &wgpu::Buffer,
        loss_sums: &wgpu::Buffer,
    ) -> DeviceOptim {
        let uniform = Uniform::new(dev, std::mem::size_of::<Params>() as u64);
        let flat = Reducer::new(dev, reduce, &model.smin, model.n, 1);
        let bg = k.flatten.bind(
            dev,
            &[
                &uniform.buf,
                &model.params,
                &model.m,
                &model.v,
                &model.grads,
                &model.frozen,
                radii,
                &model.stats,
                &model.flags,
                &model.smin,
                loss_sums,
                flat.out(),
            ],
        );
        DeviceOptim { uniform, bg, flat }
    }

    fn params(&self, model: &DeviceModel, s: &OptimStep, step: u64) -> Params {
        let c = model.adam.config;
        let bc1 = 1.0 - (c.beta1 as f64).powi(step as i32);
        let bc2 = 1.0 - (c.beta2 as f64).powi(step as i32);
        let r = &s.rates;
        Params {
            cfg: [
                model.n as u32,
                model.k3 as u32,
                s.gather as u32,
                s.flatten.is_some() as u32,
            ],
            lr: [r.means, r.log_scales, r.quats, r.opacity],
            lr_sh: [
                r.sh_dc,
                r.sh_rest,
                s.flatten.unwrap_or(0.0),
                1.0 / model.n.max(1) as f32,
            ],
            adam: [c.beta1, c.beta2, c.eps, (1.0 / bc1) as f32],
            misc: [
                (1.0 / bc2.sqrt()) as f32,
                0.5 * s.width as f32,
                0.5 * s.height as f32,
                0.0,
            ],
            reset: [0.0; 4],
        }
    }

    /// Records flatten, checks, Adam (as step `model.adam.step + 1`) and
    /// the parameter check; the caller reads `model.flags` and
    /// [`DeviceOptim::flatten_sum`] afterwards.
    pub fn record_step(
        &self,
        link: &Link,
        k: &OptimKernels,
        reduce: &Kernel,
        enc: &mut wgpu::CommandEncoder,
        model: &DeviceModel,
        s: &OptimStep,
    ) {
        let p = self.params(model, s, model.adam.step + 1);
        self.uniform.set(link, bytemuck::bytes_of(&p));
        let groups = (model.n as u32).div_ceil(256);
        enc.clear_buffer(&model.flags, 0, Some(4 * FLAG_WORDS as u64));
        if s.flatten.is_some() {
            k.flatten.dispatch(enc, &self.bg, groups);
            self.flat.record(link, reduce, enc, model.n);
        }
        k.check_grads.dispatch(enc, &self.bg, groups);
        k.adam_step.dispatch(enc, &self.bg, groups);
        k.check_params.dispatch(enc, &self.bg, groups);
    }

    /// Records the opacity reset (3DGS: every non-frozen opacity above
    /// `max_opacity` set to it, every opacity moment forgotten).
    pub fn record_reset(
        &self,
        link: &Link,
        k: &OptimKernels,
        enc: &mut wgpu::CommandEncoder,
        model: &DeviceModel,
        max_opacity: f32,
    ) {
        let mut p = Params {
            cfg: [model.n as u32, model.k3 as u32, 0, 0],
            ..bytemuck::Zeroable::zeroed()
        };
        p.reset = [
            max_opacity,
            urbangs_engine::gaussians::logit(max_opacity),
            0.0,
            0.0,
        ];
        self.uniform.set(link, bytemuck::bytes_of(&p));
        k.reset_opacity
            .dispatch(enc, &self.bg, (model.n as u32).div_ceil(256));
    }

    /// The sum of the smallest scales after a step with the flattening term.
    pub fn flatten_sum(&self) -> &wgpu::Buffer {
        self.flat.out()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::storage;
    use crate::loss::LossKernels;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use urbangs_engine::densify::reset_opacity;
    use urbangs_engine::gaussians::Gaussians;
    use urbangs_engine::loss::flatten::flatten_loss;
    use urbangs_engine::optim::{AdamConfig, GradRefs};
    use urbangs_engine::train::engine::TrainState;

    fn state(n: usize, seed: u64) -> TrainState {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut g = Gaussians::empty(1);
        let k3 = g.coeffs() * 3;
        for _ in 0..n {
            let sh: Vec<f32> = (0..k3).map(|_| rng.random_range(-1.0..1.0)).collect();
            g.push(
                std::array::from_fn(|_| rng.random_range(-2.0..2.0)),
                std::array::from_fn(|_| rng.random_range(-4.0..-1.0)),
                std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
                rng.random_range(-3.0..3.0),
                &sh,
            );
        }
        let frozen = (0..n).map(|i| i % 7 == 3).collect();
        let mut s = TrainState::new(AdamConfig::default(), g, Some(frozen));
        s.adam.step = 4;
        for mo in [
            &mut s.adam.means,
            &mut s.adam.sh,
            &mut s.adam.opacity_logits,
        ] {
            mo.m.iter_mut()
                .for_each(|x| *x = rng.random_range(-0.1..0.1));
            mo.v.iter_mut()
                .for_each(|x| *x = rng.random_range(0.0..0.01));
        }
        s.stats
            .grad_accum
            .iter_mut()
            .for_each(|x| *x = rng.random_range(0.0..1.0));
        s.stats
            .denom
            .iter_mut()
            .for_each(|x| *x = rng.random_range(0..5));
        s
    }

    /// Gradients in project_bwd's layout and the CPU's view of them.
    fn grads(n: usize, k3: usize, seed: u64) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n * (13 + k3))
            .map(|_| rng.random_range(-1.0..1.0))
            .collect()
    }

    fn rates() -> LearningRates {
        LearningRates {
            means: 1e-3,
            log_scales: 5e-3,
            quats: 1e-3,
            opacity: 0.05,
            sh_dc: 2.5e-3,
            sh_rest: 1.25e-4,
        }
    }

    struct Rig {
        link: Link,
        k: OptimKernels,
        lk: LossKernels,
        model: DeviceModel,
        optim: DeviceOptim,
        _radii: wgpu::Buffer,
    }

    fn rig(s: &TrainState, radii: &[f32]) -> Option<Rig> {
        let dev = crate::test_device()?;
        let link = Link::new(dev.clone());
        let k = OptimKernels::new(&dev);
        let lk = LossKernels::new(&dev);
        let model = DeviceModel::upload(&dev, &link, s);
        let rb = storage(&dev, "radii", 4 * radii.len() as u64);
        link.write(&rb, 0, bytemuck::cast_slice(radii));
        let sums = storage(&dev, "sums", 64);
        let optim = DeviceOptim::new(&dev, &k, &lk.reduce, &model, &rb, &sums);
        Some(Rig {
            link,
            k,
            lk,
            model,
            optim,
            _radii: rb,
        })
    }

    fn close(a: &[f32], b: &[f32], what: &str) {
        assert_eq!(a.len(), b.len(), "{what}");
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= 2e-6 * y.abs().max(1e-3),
                "{what}[{i}]: device {x} vs cpu {y}"
            );
        }
    }

    /// One device step (flatten, Adam, statistics) against the CPU's
    /// flatten_loss, Adam::step and DensifyStats::add_view.
    #[test]
    fn optimiser_step_matches_the_cpu() {
        let n = 300;
        let mut cpu = state(n, 1);
        let k3 = cpu.model.coeffs() * 3;
        let g = grads(n, k3, 2);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let radii: Vec<f32> = (0..n)
            .map(|i| {
                if i % 5 == 0 {
                    0.0
                } else {
                    rng.random_range(0.5..30.0)
                }
            })
            .collect();
        let Some(r) = rig(&cpu, &radii) else {
            return;
        };
        r.link.write(&r.model.grads, 0, bytemuck::cast_slice(&g));
        let step = OptimStep {
            rates: rates(),
            flatten: Some(0.7),
            gather: true,
            width: 64,
            height: 48,
        };
        let mut enc = r.link.encoder();
        r.optim
            .record_step(&r.link, &r.k, &r.lk.reduce, &mut enc, &r.model, &step);
        let back = r
            .link
            .read(
                enc,
                &[(&r.model.flags, 0, 40), (r.optim.flatten_sum(), 0, 4)],
            )
            .unwrap();
        let flags: Vec<u32> = bytemuck::pod_collect_to_vec(&back[0]);
        assert_eq!(first_bad(&flags, k3), None);
        let mut model = r.model;
        model.adam.step += 1;
        let got = model.download(&r.link).unwrap();

        // The CPU reference.
        let (flat, flat_grad) = flatten_loss(&cpu.model.log_scales);
        let mut ls: Vec<f32> = g[3 * n..6 * n].to_vec();
        for (a, b) in ls.iter_mut().zip(&flat_grad) {
            *a += 0.7 * b;
        }
        let sh = &g[13 * n..];
        cpu.adam
            .step(
                &mut cpu.model,
                &GradRefs {
                    means: &g[..3 * n],
                    log_scales: &ls,
                    quats: &g[6 * n..10 * n],
                    opacity_logits: &g[10 * n..11 * n],
                    sh,
                },
                &rates(),
                Some(&cpu.frozen),
            )
            .unwrap();
        cpu.stats.add_view(&g[11 * n..13 * n], &radii, 64, 48);

        let sum = bytemuck::pod_read_unaligned::<f32>(&back[1]) as f64;
        assert!(
            (sum / n as f64 - flat).abs() <= 1e-6 * flat,
            "flatten {sum} vs {flat}"
        );
        let (a, b) = (&got.model, &cpu.model);
        close(&a.means, &b.means, "means");
        close(&a.log_scales, &b.log_scales, "log_scales");
        close(&a.quats, &b.quats, "quats");
        close(&a.opacity_logits, &b.opacity_logits, "opacity");
        close(&a.sh, &b.sh, "sh");
        for (x, y, what) in [
            (&got.adam.means, &cpu.adam.means, "means"),
            (&got.adam.log_scales, &cpu.adam.log_scales, "log_scales"),
            (&got.adam.sh, &cpu.adam.sh, "sh"),
        ] {
            close(&x.m, &y.m, what);
            close(&x.v, &y.v, what);
        }
        assert_eq!(got.adam.step, cpu.adam.step);
        close(&got.stats.grad_accum, &cpu.stats.grad_accum, "grad_accum");
        assert_eq!(got.stats.denom, cpu.stats.denom);
        assert_eq!(got.stats.max_radii, cpu.stats.max_radii);
        assert_eq!(got.frozen, cpu.frozen);
    }

    #[test]
    fn non_finite_gradients_are_located_and_nothing_moves() {
        let n = 40;
        let s = state(n, 4);
        let k3 = s.model.coeffs() * 3;
        let Some(r) = rig(&s, &vec![1.0; n]) else {
            return;
        };
        let mut g = grads(n, k3, 5);
        g[13 * n + k3 * 17 + 5] = f32::NAN; // SH rest of Gaussian 17
        g[13 * n + k3 * 21 + 1] = f32::INFINITY; // SH DC of Gaussian 21
        r.link.write(&r.model.grads, 0, bytemuck::cast_slice(&g));
        let step = OptimStep {
            rates: rates(),
            flatten: None,
            gather: true,
            width: 8,
            height: 8,
        };
        let mut enc = r.link.encoder();
        r.optim
            .record_step(&r.link, &r.k, &r.lk.reduce, &mut enc, &r.model, &step);
        let back = r.link.read(enc, &[(&r.model.flags, 0, 40)]).unwrap();
        let flags: Vec<u32> = bytemuck::pod_collect_to_vec(&back[0]);
        assert_eq!(
            first_bad(&flags, k3),
            Some(Bad {
                gradient: true,
                group: Group::ShRest,
                gaussian: 17
            })
        );
        let after = r.model.download(&r.link).unwrap();
        assert_eq!(after.model, s.model, "a rejected step moves nothing");
        assert_eq!(after.stats, s.stats);
    }

    #[test]
    fn opacity_reset_matches_the_cpu() {
        let n = 64;
        let mut cpu = state(n, 6);
        let Some(r) = rig(&cpu, &vec![0.0; n]) else {
            return;
        };
        let mut enc = r.link.encoder();
        r.optim
            .record_reset(&r.link, &r.k, &mut enc, &r.model, 0.01);
        r.link.submit(enc);
        let got = r.model.download(&r.link).unwrap();
        reset_opacity(&mut cpu.model, &mut cpu.adam, Some(&cpu.frozen), 0.01);
        assert_eq!(got.model.opacity_logits, cpu.model.opacity_logits);
        assert_eq!(got.adam.opacity_logits, cpu.adam.opacity_logits);
    }
}
