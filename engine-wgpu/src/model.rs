//! The per-Gaussian state of the device-resident engine: packed
//! parameters and Adam moments (the chunk layout the kernels read: means
//! 3n, log-scales 3n, quaternions 4n, opacity logits n, SH k3·n, i.e. the
//! model's buffers one after the other), parameter gradients, the
//! densification statistics, frozen flags and the per-Gaussian scratch of
//! the optimiser, with the upload from and download to a host
//! [`TrainState`].

use urbangs_engine::densify::DensifyStats;
use urbangs_engine::gaussians::Gaussians;
use urbangs_engine::optim::Adam;
use urbangs_engine::optim::adam::Moments;
use urbangs_engine::train::engine::TrainState;

use crate::device::GpuDevice;
use crate::kernels::storage;
use crate::link::Link;

/// Non-SH parameter floats per Gaussian (means, log-scales, quaternion,
/// opacity).
pub const BASE_FLOATS: usize = 11;
/// Gradient floats per Gaussian besides SH (project_bwd adds mean2d).
pub const GRAD_BASE_FLOATS: usize = 13;
/// Words of the non-finite flags (adam.wgsl).
pub const FLAG_WORDS: usize = 10;

pub(crate) struct DeviceModel {
    pub n: usize,
    pub sh_degree: u32,
    /// SH values per Gaussian.
    pub k3: usize,
    pub adam: Adam,
    pub params: wgpu::Buffer,
    pub m: wgpu::Buffer,
    pub v: wgpu::Buffer,
    pub grads: wgpu::Buffer,
    pub frozen: wgpu::Buffer,
    pub stats: wgpu::Buffer,
    pub smin: wgpu::Buffer,
    pub flags: wgpu::Buffer,
}

fn concat(parts: [&[f32]; 5]) -> Vec<f32> {
    parts.concat()
}

/// Splits a packed buffer into the five groups.
fn split(v: &[f32], n: usize, k3: usize) -> [Vec<f32>; 5] {
    let mut at = 0;
    [3 * n, 3 * n, 4 * n, n, k3 * n].map(|len| {
        let part = v[at..at + len].to_vec();
        at += len;
        part
    })
}

impl DeviceModel {
    /// Bytes of one packed parameter buffer.
    pub fn param_bytes(n: usize, k3: usize) -> u64 {
        (4 * n * (BASE_FLOATS + k3)) as u64
    }

    /// Zeroed buffers for `n` Gaussians with `k3` SH values each (Adam's
    /// constants and step count from `adam`, its moments ignored).
    pub fn zeroed(
        dev: &GpuDevice,
        n: usize,
        k3: usize,
        sh_degree: u32,
        adam: &Adam,
    ) -> DeviceModel {
        let make = |label: &str, bytes: u64| storage(dev, label, bytes);
        let pb = Self::param_bytes(n, k3);
        DeviceModel {
            n,
            sh_degree,
            k3,
            adam: Adam {
                means: Moments::default(),
                log_scales: Moments::default(),
                quats: Moments::default(),
                opacity_logits: Moments::default(),
                sh: Moments::default(),
                ..adam.clone()
            },
            params: make("parameters", pb),
            m: make("adam m", pb),
            v: make("adam v", pb),
            grads: make("gradients", (4 * n * (GRAD_BASE_FLOATS + k3)) as u64),
            frozen: make("frozen", 4 * n as u64),
            stats: make("densification statistics", 12 * n as u64),
            smin: make("smallest scales", 4 * n as u64),
            flags: make("non-finite flags", 4 * FLAG_WORDS as u64),
        }
    }

    /// The state on the device (its Adam moments and statistics too).
    pub fn upload(dev: &GpuDevice, link: &Link, state: &TrainState) -> DeviceModel {
        let g = &state.model;
        let (n, k3) = (g.len(), g.coeffs() * 3);
        let a = &state.adam;
        let model = DeviceModel::zeroed(dev, n, k3, g.sh_degree, a);
        let params = concat([&g.means, &g.log_scales, &g.quats, &g.opacity_logits, &g.sh]);
        link.write(&model.params, 0, bytemuck::cast_slice(&params));
        for (buf, pick) in [
            (
                &model.m,
                (|mo: &Moments| &mo.m) as fn(&Moments) -> &Vec<f32>,
            ),
            (&model.v, |mo: &Moments| &mo.v),
        ] {
            let packed = concat([
                pick(&a.means),
                pick(&a.log_scales),
                pick(&a.quats),
                pick(&a.opacity_logits),
                pick(&a.sh),
            ]);
            link.write(buf, 0, bytemuck::cast_slice(&packed));
        }
        let frozen: Vec<u32> = state.frozen.iter().map(|&f| f as u32).collect();
        link.write(&model.frozen, 0, bytemuck::cast_slice(&frozen));
        let s = &state.stats;
        let stats: Vec<u32> = (0..n)
            .flat_map(|i| {
                [
                    s.grad_accum[i].to_bits(),
                    s.denom[i],
                    s.max_radii[i].to_bits(),
                ]
            })
            .collect();
        link.write(&model.stats, 0, bytemuck::cast_slice(&stats));
        model
    }

    /// The whole state back in host memory.
    pub fn download(&self, link: &Link) -> Result<TrainState, String> {
        let (n, k3) = (self.n, self.k3);
        let pb = Self::param_bytes(n, k3);
        let back = link.read(
            link.encoder(),
            &[
                (&self.params, 0, pb),
                (&self.m, 0, pb),
                (&self.v, 0, pb),
                (&self.stats, 0, 12 * n as u64),
                (&self.frozen, 0, 4 * n as u64),
            ],
        )?;
        let floats = |b: &[u8]| -> Vec<f32> { bytemuck::pod_collect_to_vec(b) };
        let [means, log_scales, quats, opacity_logits, sh] = split(&floats(&back[0]), n, k3);
        let model = Gaussians {
            sh_degree: self.sh_degree,
            means,
            log_scales,
            quats,
            opacity_logits,
            sh,
        };
        let [mm, ml, mq, mo, ms] = split(&floats(&back[1]), n, k3);
        let [vm, vl, vq, vo, vs] = split(&floats(&back[2]), n, k3);
        let moments = |m, v| Moments { m, v };
        let adam = Adam {
            means: moments(mm, vm),
            log_scales: moments(ml, vl),
            quats: moments(mq, vq),
            opacity_logits: moments(mo, vo),
            sh: moments(ms, vs),
            ..self.adam.clone()
        };
        let words: Vec<u32> = bytemuck::pod_collect_to_vec(&back[3]);
        let stats = DensifyStats {
            grad_accum: words
                .chunks_exact(3)
                .map(|w| f32::from_bits(w[0]))
                .collect(),
            denom: words.chunks_exact(3).map(|w| w[1]).collect(),
            max_radii: words
                .chunks_exact(3)
                .map(|w| f32::from_bits(w[2]))
                .collect(),
        };
        let frozen: Vec<u32> = bytemuck::pod_collect_to_vec(&back[4]);
        Ok(TrainState {
            model,
            adam,
            stats,
            frozen: frozen.iter().map(|&f| f != 0).collect(),
        })
    }
}
