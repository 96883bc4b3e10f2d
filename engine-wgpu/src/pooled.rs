//! The generic kernels of `kernels.rs` — exclusive scan and stable radix
//! sort — with their scratch buffers, uniforms and bind groups made once
//! for a capacity, so running them creates nothing (what the
//! device-resident engine's steady state needs; the per-call versions in
//! `Kernels` serve the rasteriser).

use crate::device::GpuDevice;
use crate::kernels::{Kernels, SORT_BLOCK, storage};
use crate::link::{Link, Uniform};

/// In-place exclusive prefix sum of up to `capacity` u32 of one buffer.
pub(crate) struct Scan {
    /// Per level: its uniform, block sums and bind group.
    levels: Vec<(Uniform, wgpu::Buffer, wgpu::BindGroup)>,
}

impl Scan {
    pub fn new(dev: &GpuDevice, k: &Kernels, data: &wgpu::Buffer, capacity: usize) -> Scan {
        let mut levels: Vec<(Uniform, wgpu::Buffer, wgpu::BindGroup)> = Vec::new();
        let mut count = capacity.max(1);
        loop {
            let blocks = count.div_ceil(256);
            let u = Uniform::new(dev, 16);
            let sums = storage(dev, "scan sums", 4 * blocks as u64);
            let input = levels.last().map_or(data, |l| &l.1);
            let bg = k.scan_blocks.bind(dev, &[&u.buf, input, &sums]);
            levels.push((u, sums, bg));
            if blocks == 1 {
                break;
            }
            count = blocks;
        }
        Scan { levels }
    }

    pub fn record(&self, link: &Link, k: &Kernels, enc: &mut wgpu::CommandEncoder, count: u32) {
        if count > 0 {
            self.level(link, k, enc, 0, count);
        }
    }

    fn level(
        &self,
        link: &Link,
        k: &Kernels,
        enc: &mut wgpu::CommandEncoder,
        i: usize,
        count: u32,
    ) {
        let blocks = count.div_ceil(256);
        let (u, _, bg) = &self.levels[i];
        u.set(link, bytemuck::cast_slice(&[count, blocks, 0, 0]));
        k.scan_blocks.dispatch(enc, bg, blocks);
        if blocks > 1 {
            self.level(link, k, enc, i + 1, blocks);
            k.add_sums.dispatch(enc, bg, blocks);
        }
    }
}

/// Stable sort of up to `capacity` (key, value) pairs by their low bits,
/// in place (`tmp_*` are scratch of the same size).
pub(crate) struct Sort {
    /// One per 4-bit pass, alternating direction: uniform, bind group.
    passes: Vec<(Uniform, wgpu::BindGroup)>,
    hist_scan: Scan,
}

/// Passes of 4 bits for `bits`, even so the result ends where it started.
fn passes(bits: u32) -> usize {
    bits.div_ceil(4).max(1).next_multiple_of(2) as usize
}

impl Sort {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        dev: &GpuDevice,
        k: &Kernels,
        keys: &wgpu::Buffer,
        vals: &wgpu::Buffer,
        tmp_keys: &wgpu::Buffer,
        tmp_vals: &wgpu::Buffer,
        capacity: usize,
        max_bits: u32,
    ) -> Sort {
        let blocks = (capacity.max(1) as u32).div_ceil(SORT_BLOCK) as usize;
        let hist = storage(dev, "radix histogram", 16 * 4 * blocks as u64);
        let hist_scan = Scan::new(dev, k, &hist, 16 * blocks);
        let passes = (0..passes(max_bits))
            .map(|p| {
                let (ki, vi, ko, vo) = if p % 2 == 0 {
                    (keys, vals, tmp_keys, tmp_vals)
                } else {
                    (tmp_keys, tmp_vals, keys, vals)
                };
                let u = Uniform::new(dev, 16);
                let bg = k.hist.bind(dev, &[&u.buf, ki, vi, &hist, ko, vo]);
                (u, bg)
            })
            .collect();
        Sort { passes, hist_scan }
    }

    /// Sorts the first `count` pairs by their low `bits` bits (at most the
    /// `max_bits` of construction).
    pub fn record(
        &self,
        link: &Link,
        k: &Kernels,
        enc: &mut wgpu::CommandEncoder,
        count: u32,
        bits: u32,
    ) {
        if count <= 1 {
            return;
        }
        let n = passes(bits);
        assert!(
            n <= self.passes.len(),
            "sort built for fewer bits than {bits}"
        );
        let blocks = count.div_ceil(SORT_BLOCK);
        for (p, (u, bg)) in self.passes[..n].iter().enumerate() {
            u.set(
                link,
                bytemuck::cast_slice(&[count, 4 * p as u32, blocks, 0]),
            );
            k.hist.dispatch(enc, bg, blocks);
            self.hist_scan.record(link, k, enc, 16 * blocks);
            k.scatter.dispatch(enc, bg, blocks);
        }
    }
}
