//! 3DGS density control on the device (`densify.wgsl`): the candidates
//! sorted by mean gradient, the cap, clone and split (two samples per
//! split), the pruning rule and the stream compaction into a new
//! [`DeviceModel`] with prefix sums — what
//! `urbangs_engine::densify::densify_and_prune` does on the host, with
//! the same draws from the run's RNG (the host draws the split samples'
//! normals and uploads them, 24 bytes per split). Besides those, only
//! counts cross the bus: capped, clones and splits (to size the extended
//! model), survivors and pruned. Buffers are made here: densification
//! steps are not steady state.

use rand_chacha::ChaCha8Rng;
use urbangs_engine::densify::{DensifyConfig, DensifyReport, normal};

use crate::device::GpuDevice;
use crate::kernels::{B, Kernel, Kernels, QUAT, storage};
use crate::link::{Link, Uniform};
use crate::model::DeviceModel;
use crate::pooled::{Scan, Sort};

pub(crate) struct DensifyKernels {
    mark: Kernel,
    take: Kernel,
    flags: Kernel,
    extend: Kernel,
    prune_mark: Kernel,
    compact: Kernel,
}

impl DensifyKernels {
    pub fn new(dev: &GpuDevice) -> DensifyKernels {
        use B::*;
        let src = format!("{QUAT}\n{}", include_str!("shaders/densify.wgsl"));
        let mut binds = vec![Uniform, Read, Read, Read, Read, Read];
        binds.extend([Write; 16]);
        binds.push(Read);
        let k = |entry| Kernel::new(dev, &src, entry, &binds);
        DensifyKernels {
            mark: k("mark"),
            take: k("take"),
            flags: k("flags"),
            extend: k("extend"),
            prune_mark: k("prune_mark"),
            compact: k("compact"),
        }
    }
}

/// `DensifyParams` of densify.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    sizes: [u32; 4],
    plan: [u32; 4],
    thr: [f32; 4],
    big: [f32; 4],
    centre: [f32; 4],
    slots: [u32; 4],
}

impl Params {
    /// The first pass's parameters for `n` Gaussians with `k3` SH values
    /// each; the later passes fill in the extended and kept sizes.
    fn new(n: usize, k3: usize, cfg: &DensifyConfig, extent: f32, prune_big: bool) -> Params {
        let bg = cfg.background;
        Params {
            sizes: [n as u32, k3 as u32, 0, 0],
            plan: [
                cfg.max_gaussians.saturating_sub(n).min(u32::MAX as usize) as u32,
                prune_big as u32,
                bg.is_some() as u32,
                0,
            ],
            thr: [
                cfg.grad_threshold,
                cfg.percent_dense * extent,
                cfg.min_opacity,
                cfg.max_screen_size,
            ],
            big: [
                cfg.big_world_fraction * extent,
                bg.map_or(0.0, |b| b.radius),
                0.0,
                0.0,
            ],
            centre: bg.map_or([0.0; 4], |b| [b.centre[0], b.centre[1], b.centre[2], 0.0]),
            slots: [0; 4],
        }
    }
}

fn groups(n: usize) -> u32 {
    (n as u32).div_ceil(256)
}

fn word(bytes: &[u8], i: usize) -> u32 {
    bytemuck::pod_read_unaligned(&bytes[4 * i..4 * i + 4])
}

/// One densify-and-prune step of `model` on the device with the run's
/// `rng`; the new model (zero statistics) and what was done. Fails when
/// the extended model would not fit one binding or the device fails.
#[allow(clippy::too_many_arguments)]
pub(crate) fn densify_and_prune(
    dev: &GpuDevice,
    link: &Link,
    k: &Kernels,
    dk: &DensifyKernels,
    model: &DeviceModel,
    cfg: &DensifyConfig,
    extent: f32,
    prune_big: bool,
    rng: &mut ChaCha8Rng,
) -> Result<(DeviceModel, DensifyReport), String> {
    assert_eq!(
        cfg.split_samples, 2,
        "the device path splits into two samples"
    );
    let n = model.n;
    let s = |label: &str, bytes: u64| storage(dev, label, bytes);
    let keys = s("densify keys", 4 * n as u64);
    let vals = s("densify order", 4 * n as u64);
    let tmp_k = s("sort scratch", 4 * n as u64);
    let tmp_v = s("sort scratch", 4 * n as u64);
    let kind = s("densify kind", 4 * n as u64);
    let clone_slot = s("clone slots", 4 * (n as u64 + 1));
    let split_slot = s("split slots", 4 * (n as u64 + 1));
    let counters = s("densify counters", 16);
    let none = s("unused", 16);
    let no_draws = s("unused", 16);
    let mut p = Params::new(n, model.k3, cfg, extent, prune_big);
    let uniform = Uniform::new(dev, std::mem::size_of::<Params>() as u64);
    let bind = |x: [&wgpu::Buffer; 6], o: [&wgpu::Buffer; 4], noise: &wgpu::Buffer| {
        dk.mark.bind(
            dev,
            &[
                &uniform.buf,
                &model.params,
                &model.m,
                &model.v,
                &model.stats,
                &model.frozen,
                &keys,
                &vals,
                &kind,
                &clone_slot,
                &split_slot,
                &counters,
                x[0],
                x[1],
                x[2],
                x[3],
                x[4],
                x[5],
                o[0],
                o[1],
                o[2],
                o[3],
                noise,
            ],
        )
    };

    // Candidates, cap, clone/split slots.
    uniform.set(link, bytemuck::bytes_of(&p));
    let bg1 = bind([&none; 6], [&none; 4], &no_draws);
    let sort = Sort::new(dev, k, &keys, &vals, &tmp_k, &tmp_v, n, 32);
    let clone_scan = Scan::new(dev, k, &clone_slot, n + 1);
    let split_scan = Scan::new(dev, k, &split_slot, n + 1);
    let mut enc = link.encoder();
    enc.clear_buffer(&counters, 0, None);
    dk.mark.dispatch(&mut enc, &bg1, groups(n));
    sort.record(link, k, &mut enc, n as u32, 32);
    dk.take.dispatch(&mut enc, &bg1, groups(n));
    dk.flags.dispatch(&mut enc, &bg1, groups(n + 1));
    clone_scan.record(link, k, &mut enc, n as u32 + 1);
    split_scan.record(link, k, &mut enc, n as u32 + 1);
    let back = link.read(
        enc,
        &[
            (&clone_slot, 4 * n as u64, 4),
            (&split_slot, 4 * n as u64, 4),
            (&counters, 0, 8),
        ],
    )?;
    let (clones, splits) = (word(&back[0], 0) as usize, word(&back[1], 0) as usize);
    let capped = word(&back[2], 1) as usize;

    // The extended model and what survives.
    let m = n + clones + 2 * splits;
    let pb = DeviceModel::param_bytes(m, model.k3);
    if pb > dev.max_binding() {
        return Err(format!(
            "densification would grow the model to {m} Gaussians ({pb}-byte buffers) but adapter `{}` \
             binds at most {}; lower max_gaussians",
            dev.info.name,
            dev.max_binding()
        ));
    }
    let x_params = s("extended parameters", pb);
    let x_m = s("extended adam m", pb);
    let x_v = s("extended adam v", pb);
    let x_frozen = s("extended frozen", 4 * m as u64);
    let x_radii = s("extended radii", 4 * m as u64);
    let keep = s("survivors", 4 * (m as u64 + 1));
    p.sizes[2] = m as u32;
    p.slots = [clones as u32, splits as u32, 0, 0];
    uniform.set(link, bytemuck::bytes_of(&p));
    let draws: Vec<f32> = (0..6 * splits).map(|_| normal(rng)).collect();
    let noise = s("split draws", 4 * draws.len() as u64);
    link.write(&noise, 0, bytemuck::cast_slice(&draws));
    let x = [&x_params, &x_m, &x_v, &x_frozen, &x_radii, &keep];
    let bg2 = bind(x, [&none; 4], &noise);
    let keep_scan = Scan::new(dev, k, &keep, m + 1);
    let mut enc = link.encoder();
    dk.extend.dispatch(&mut enc, &bg2, groups(n));
    dk.prune_mark.dispatch(&mut enc, &bg2, groups(m + 1));
    keep_scan.record(link, k, &mut enc, m as u32 + 1);
    let back = link.read(enc, &[(&keep, 4 * m as u64, 4), (&counters, 8, 4)])?;
    let kept = word(&back[0], 0) as usize;
    let pruned = word(&back[1], 0) as usize;

    // The compacted model.
    let out = DeviceModel::zeroed(dev, kept, model.k3, model.sh_degree, &model.adam);
    p.sizes[3] = kept as u32;
    uniform.set(link, bytemuck::bytes_of(&p));
    let bg3 = bind(x, [&out.params, &out.m, &out.v, &out.frozen], &noise);
    let mut enc = link.encoder();
    dk.compact.dispatch(&mut enc, &bg3, groups(m));
    link.submit(enc);
    Ok((
        out,
        DensifyReport {
            cloned: clones,
            split: splits,
            pruned,
            capped,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use urbangs_engine::densify::{self, BackgroundSphere};
    use urbangs_engine::gaussians::Gaussians;
    use urbangs_engine::optim::AdamConfig;
    use urbangs_engine::train::engine::TrainState;

    /// Gaussians of mixed sizes and opacities with statistics that make
    /// some of them candidates; a few frozen, a few in the background, a
    /// third too transparent to survive (and never candidates, so every
    /// split sample survives and they all end the model).
    fn state(n: usize) -> TrainState {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut g = Gaussians::empty(1);
        let k3 = g.coeffs() * 3;
        for i in 0..n {
            let far = i % 17 == 0;
            let r = if far { 40.0 } else { 2.0 };
            let sh: Vec<f32> = (0..k3).map(|_| rng.random_range(-1.0..1.0)).collect();
            g.push(
                std::array::from_fn(|_| rng.random_range(-r..r)),
                std::array::from_fn(|_| rng.random_range(-5.0..-1.0)),
                std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
                if i % 3 == 0 {
                    -6.5
                } else {
                    rng.random_range(-4.0..3.0)
                },
                &sh,
            );
        }
        let frozen = (0..n).map(|i| i % 13 == 5).collect();
        let mut s = TrainState::new(AdamConfig::default(), g, Some(frozen));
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
        for i in (0..n).filter(|i| i % 3 != 0) {
            s.stats.denom[i] = rng.random_range(0..4);
            s.stats.grad_accum[i] = s.stats.denom[i] as f32 * rng.random_range(0.0..4e-4);
            s.stats.max_radii[i] = rng.random_range(0.0..30.0);
        }
        s
    }

    fn config(max_gaussians: usize) -> DensifyConfig {
        DensifyConfig {
            max_gaussians,
            background: Some(BackgroundSphere {
                centre: [0.0; 3],
                radius: 10.0,
            }),
            ..DensifyConfig::default()
        }
    }

    /// The device step against densify::densify_and_prune: the same
    /// counts, the same surviving originals and clones (parameters and
    /// moments, in order), split samples with their source's rotation,
    /// opacity and SH, scales divided by 1.6 and the CPU's means.
    #[test]
    fn densify_matches_the_cpu() {
        let Some(dev) = crate::test_device() else {
            return;
        };
        let link = Link::new(dev.clone());
        let k = Kernels::new(&dev);
        let dk = DensifyKernels::new(&dev);
        let n = 700;
        for (max, prune_big) in [(usize::MAX, true), (n + 40, false)] {
            let cfg = config(max);
            let extent = 30.0;
            let s0 = state(n);
            let model = DeviceModel::upload(&dev, &link, &s0);
            let mut gpu_rng = ChaCha8Rng::seed_from_u64(1);
            let (out, report) = densify_and_prune(
                &dev,
                &link,
                &k,
                &dk,
                &model,
                &cfg,
                extent,
                prune_big,
                &mut gpu_rng,
            )
            .unwrap();
            let got = out.download(&link).unwrap();
            let mut cpu = s0.clone();
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            let want = densify::densify_and_prune(
                &mut cpu.model,
                &mut cpu.adam,
                &mut cpu.stats,
                Some(&mut cpu.frozen),
                &cfg,
                extent,
                prune_big,
                &mut rng,
            );
            assert_eq!(report, want, "max {max}");
            assert!(
                want.cloned > 0 && want.split > 0 && want.pruned > 0,
                "{want:?}"
            );
            if max < usize::MAX {
                assert!(want.capped > 0, "the cap binds: {want:?}");
            }
            let (a, b) = (&got.model, &cpu.model);
            assert_eq!(a.len(), b.len());
            assert_eq!(got.frozen, cpu.frozen);
            assert_eq!(got.stats, cpu.stats);
            let k3 = a.coeffs() * 3;
            for i in 0..a.len() {
                assert_eq!(
                    a.quats[4 * i..4 * i + 4],
                    b.quats[4 * i..4 * i + 4],
                    "quat {i}"
                );
                assert_eq!(a.opacity_logits[i], b.opacity_logits[i], "opacity {i}");
                assert_eq!(
                    a.sh[k3 * i..k3 * (i + 1)],
                    b.sh[k3 * i..k3 * (i + 1)],
                    "sh {i}"
                );
                for c in 0..3 {
                    let (x, y) = (a.log_scales[3 * i + c], b.log_scales[3 * i + c]);
                    assert!((x - y).abs() <= 1e-5, "log scale {i}: {x} vs {y}");
                }
            }
            // Both drew the same normals from the same RNG stream: the
            // Gaussians before the split samples are bit-identical, the
            // samples' means differ by the rotation's rounding.
            assert_eq!(gpu_rng, rng, "the same draws");
            let splits_at = b.len() - 2 * want.split;
            assert_eq!(a.means[..3 * splits_at], b.means[..3 * splits_at]);
            assert_eq!(got.adam.means.m, cpu.adam.means.m);
            assert_eq!(got.adam.sh.v, cpu.adam.sh.v);
            assert_eq!(got.adam.opacity_logits, cpu.adam.opacity_logits);
            for i in 3 * splits_at..a.means.len() {
                let (x, y) = (a.means[i], b.means[i]);
                assert!(
                    (x - y).abs() <= 1e-5 * (1.0 + y.abs()),
                    "mean {i}: {x} vs {y}"
                );
            }
        }
    }
}
