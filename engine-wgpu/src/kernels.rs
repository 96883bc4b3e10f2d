//! Compiled compute pipelines and the host side of the generic kernels:
//! WGSL assembly (shared header, SH, float-atomic flavour), explicit bind
//! group layouts, 2D dispatch of large grids, the recursive exclusive scan
//! and the stable radix sort passes.

use wgpu::util::DeviceExt;

use crate::device::GpuDevice;

const COMMON: &str = include_str!("shaders/common.wgsl");
const SH: &str = include_str!("shaders/sh.wgsl");
/// The projection prologue of `project.wgsl` and `project_bwd.wgsl`.
const FOOTPRINT: &str = include_str!("shaders/footprint.wgsl");
/// The quaternion rotation shared by the projection and the split samples.
pub(crate) const QUAT: &str = include_str!("shaders/quat.wgsl");

/// Binding kinds, in binding order.
#[derive(Clone, Copy)]
pub(crate) enum B {
    Uniform,
    Read,
    Write,
}

pub(crate) struct Kernel {
    pipeline: wgpu::ComputePipeline,
    layout: wgpu::BindGroupLayout,
}

/// Expands `ATOMIC_ADD(buf)` into `fn buf_add(i: u32, v: f32)` and
/// `F32_ATOMIC` into the atomic's scalar type: native `atomic<f32>` when
/// the device has SHADER_FLOAT32_ATOMIC, else a compare-exchange loop on
/// `atomic<u32>` holding the float's bits.
pub(crate) fn expand_atomics(src: &str, native: bool) -> String {
    let mut out = String::with_capacity(src.len() + 512);
    for line in src.lines() {
        if let Some(name) = line
            .trim()
            .strip_prefix("ATOMIC_ADD(")
            .and_then(|r| r.strip_suffix(')'))
        {
            if native {
                out.push_str(&format!(
                    "fn {name}_add(i: u32, v: f32) {{ atomicAdd(&{name}[i], v); }}\n"
                ));
            } else {
                out.push_str(&format!(
                    "fn {name}_add(i: u32, v: f32) {{\n    var old = atomicLoad(&{name}[i]);\n    loop {{\n        let r = atomicCompareExchangeWeak(&{name}[i], old, bitcast<u32>(bitcast<f32>(old) + v));\n        if r.exchanged {{ break; }}\n        old = r.old_value;\n    }}\n}}\n"
                ));
            }
        } else {
            out.push_str(line);
            out.push('\n');
        }
    }
    out.replace("F32_ATOMIC", if native { "f32" } else { "u32" })
}

impl Kernel {
    pub(crate) fn new(dev: &GpuDevice, src: &str, entry: &str, binds: &[B]) -> Kernel {
        let d = &dev.device;
        let module = d.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some(entry),
            source: wgpu::ShaderSource::Wgsl(src.into()),
        });
        let entries: Vec<wgpu::BindGroupLayoutEntry> = binds
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupLayoutEntry {
                binding: i as u32,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: match b {
                        B::Uniform => wgpu::BufferBindingType::Uniform,
                        B::Read => wgpu::BufferBindingType::Storage { read_only: true },
                        B::Write => wgpu::BufferBindingType::Storage { read_only: false },
                    },
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            })
            .collect();
        let layout = d.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some(entry),
            entries: &entries,
        });
        let pl = d.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some(entry),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = d.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(entry),
            layout: Some(&pl),
            module: &module,
            entry_point: Some(entry),
            compilation_options: Default::default(),
            cache: None,
        });
        Kernel { pipeline, layout }
    }

    pub(crate) fn bind(&self, dev: &GpuDevice, bufs: &[&wgpu::Buffer]) -> wgpu::BindGroup {
        let entries: Vec<wgpu::BindGroupEntry> = bufs
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: b.as_entire_binding(),
            })
            .collect();
        dev.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &self.layout,
            entries: &entries,
        })
    }

    /// Dispatches `groups` workgroups as a `(≤ 65535, y)` grid (shaders
    /// linearise with `group_index` and bound-check).
    pub(crate) fn run(
        &self,
        dev: &GpuDevice,
        enc: &mut wgpu::CommandEncoder,
        bufs: &[&wgpu::Buffer],
        groups: u32,
    ) {
        if groups == 0 {
            return;
        }
        let x = groups.min(65535);
        self.run_grid(dev, enc, bufs, (x, groups.div_ceil(x)));
    }

    pub(crate) fn run_grid(
        &self,
        dev: &GpuDevice,
        enc: &mut wgpu::CommandEncoder,
        bufs: &[&wgpu::Buffer],
        grid: (u32, u32),
    ) {
        let bg = self.bind(dev, bufs);
        self.dispatch_grid(enc, &bg, grid);
    }

    /// [`Kernel::run`] with a bind group made once by [`Kernel::bind`]
    /// (the device engine's steady state creates none).
    pub(crate) fn dispatch(
        &self,
        enc: &mut wgpu::CommandEncoder,
        bg: &wgpu::BindGroup,
        groups: u32,
    ) {
        if groups == 0 {
            return;
        }
        let x = groups.min(65535);
        self.dispatch_grid(enc, bg, (x, groups.div_ceil(x)));
    }

    pub(crate) fn dispatch_grid(
        &self,
        enc: &mut wgpu::CommandEncoder,
        bg: &wgpu::BindGroup,
        (x, y): (u32, u32),
    ) {
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor::default());
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, bg, &[]);
        pass.dispatch_workgroups(x, y, 1);
    }
}

/// Every pipeline of the engine, compiled once per device.
pub(crate) struct Kernels {
    pub project: Kernel,
    pub gather: Kernel,
    pub emit: Kernel,
    pub ranges: Kernel,
    pub raster_fwd: Kernel,
    pub raster_bwd: Kernel,
    pub project_bwd: Kernel,
    pub scan_blocks: Kernel,
    pub add_sums: Kernel,
    pub hist: Kernel,
    pub scatter: Kernel,
}

/// Elements per radix-sort block (`radix.wgsl`).
pub(crate) const SORT_BLOCK: u32 = 2048;

impl Kernels {
    pub(crate) fn new(dev: &GpuDevice) -> Kernels {
        use B::*;
        let native = dev.float32_atomics;
        let src = |file: &str| expand_atomics(&format!("{COMMON}\n{SH}\n{file}"), native);
        let with_footprint = |file: &str| src(&format!("{QUAT}\n{FOOTPRINT}\n{file}"));
        let project = with_footprint(include_str!("shaders/project.wgsl"));
        let bin = src(include_str!("shaders/bin.wgsl"));
        let fwd = src(include_str!("shaders/raster_fwd.wgsl"));
        let bwd = src(include_str!("shaders/raster_bwd.wgsl"));
        let pbwd = with_footprint(include_str!("shaders/project_bwd.wgsl"));
        let scan = include_str!("shaders/scan.wgsl");
        let radix = include_str!("shaders/radix.wgsl");
        let bin_binds = [
            Uniform, Read, Read, Read, Write, Write, Write, Write, Uniform,
        ];
        Kernels {
            project: Kernel::new(
                dev,
                &project,
                "project",
                &[
                    Uniform, Uniform, Read, Write, Write, Write, Write, Write, Write,
                ],
            ),
            gather: Kernel::new(dev, &bin, "gather", &bin_binds),
            emit: Kernel::new(dev, &bin, "emit", &bin_binds),
            ranges: Kernel::new(dev, &bin, "find_ranges", &bin_binds),
            raster_fwd: Kernel::new(
                dev,
                &fwd,
                "raster_fwd",
                &[
                    Uniform, Read, Read, Read, Read, Write, Write, Write, Write, Write,
                ],
            ),
            raster_bwd: Kernel::new(
                dev,
                &bwd,
                "raster_bwd",
                &[Uniform, Read, Read, Read, Read, Read, Read, Read, Write],
            ),
            project_bwd: Kernel::new(
                dev,
                &pbwd,
                "project_bwd",
                &[Uniform, Uniform, Read, Read, Read, Write],
            ),
            scan_blocks: Kernel::new(dev, scan, "scan_blocks", &[Uniform, Write, Write]),
            add_sums: Kernel::new(dev, scan, "add_sums", &[Uniform, Write, Write]),
            hist: Kernel::new(
                dev,
                radix,
                "hist_pass",
                &[Uniform, Read, Read, Write, Write, Write],
            ),
            scatter: Kernel::new(
                dev,
                radix,
                "scatter_pass",
                &[Uniform, Read, Read, Write, Write, Write],
            ),
        }
    }

    /// In-place exclusive prefix sum of the first `count` u32 of `buf`.
    pub(crate) fn scan(
        &self,
        dev: &GpuDevice,
        enc: &mut wgpu::CommandEncoder,
        buf: &wgpu::Buffer,
        count: u32,
    ) {
        if count == 0 {
            return;
        }
        let blocks = count.div_ceil(256);
        let sums = storage(dev, "scan sums", blocks as u64 * 4);
        let params = uniform(dev, &[count, blocks, 0, 0]);
        self.scan_blocks
            .run(dev, enc, &[&params, buf, &sums], blocks);
        if blocks > 1 {
            self.scan(dev, enc, &sums, blocks);
            self.add_sums.run(dev, enc, &[&params, buf, &sums], blocks);
        }
    }

    /// Stable sort of `count` (key, value) pairs by the low `bits` bits of
    /// the key, in place (`tmp_*` are scratch of the same size). Runs an
    /// even number of 4-bit passes so the result ends in `keys`/`vals`.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn sort(
        &self,
        dev: &GpuDevice,
        enc: &mut wgpu::CommandEncoder,
        keys: &wgpu::Buffer,
        vals: &wgpu::Buffer,
        tmp_keys: &wgpu::Buffer,
        tmp_vals: &wgpu::Buffer,
        count: u32,
        bits: u32,
    ) {
        if count <= 1 {
            return;
        }
        let passes = bits.div_ceil(4).max(1).next_multiple_of(2);
        let blocks = count.div_ceil(SORT_BLOCK);
        let hist = storage(dev, "radix histogram", 16 * blocks as u64 * 4);
        for pass in 0..passes {
            let (ki, vi, ko, vo) = if pass % 2 == 0 {
                (keys, vals, tmp_keys, tmp_vals)
            } else {
                (tmp_keys, tmp_vals, keys, vals)
            };
            let params = uniform(dev, &[count, 4 * pass, blocks, 0]);
            let bufs = [&params, ki, vi, &hist, ko, vo];
            self.hist.run(dev, enc, &bufs, blocks);
            self.scan(dev, enc, &hist, 16 * blocks);
            self.scatter.run(dev, enc, &bufs, blocks);
        }
    }
}

/// A zeroed storage buffer of at least 16 bytes (empty bindings are invalid).
pub(crate) fn storage(dev: &GpuDevice, label: &str, bytes: u64) -> wgpu::Buffer {
    dev.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: bytes.max(16).next_multiple_of(4),
        usage: wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::COPY_SRC
            | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

/// A storage buffer holding `data`.
pub(crate) fn storage_init(dev: &GpuDevice, label: &str, data: &[u8]) -> wgpu::Buffer {
    if data.len() < 16 {
        let mut padded = data.to_vec();
        padded.resize(16, 0);
        return storage_init(dev, label, &padded);
    }
    dev.device
        .create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(label),
            contents: data,
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
        })
}

/// A uniform buffer of u32 words (16-byte multiple).
pub(crate) fn uniform(dev: &GpuDevice, words: &[u32]) -> wgpu::Buffer {
    uniform_bytes(dev, bytemuck::cast_slice(words))
}

pub(crate) fn uniform_bytes(dev: &GpuDevice, bytes: &[u8]) -> wgpu::Buffer {
    dev.device
        .create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("params"),
            contents: bytes,
            usage: wgpu::BufferUsages::UNIFORM,
        })
}

/// Copies `(buffer, bytes)` regions back to the host (one submission, one wait).
pub(crate) fn read_back(
    dev: &GpuDevice,
    mut enc: wgpu::CommandEncoder,
    regions: &[(&wgpu::Buffer, u64, u64)],
) -> Result<Vec<Vec<u8>>, String> {
    let staging: Vec<wgpu::Buffer> = regions
        .iter()
        .map(|&(src, offset, bytes)| {
            let size = bytes.max(4).next_multiple_of(4);
            let st = dev.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("readback"),
                size,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            if bytes > 0 {
                enc.copy_buffer_to_buffer(src, offset, &st, 0, bytes.next_multiple_of(4));
            }
            st
        })
        .collect();
    dev.queue.submit([enc.finish()]);
    for st in &staging {
        st.slice(..).map_async(wgpu::MapMode::Read, |_| {});
    }
    dev.device
        .poll(wgpu::PollType::wait_indefinitely())
        .map_err(|e| format!("waiting for the device failed: {e}"))?;
    staging
        .iter()
        .zip(regions)
        .map(|(st, &(_, _, bytes))| {
            let view = st
                .slice(..)
                .get_mapped_range()
                .map_err(|e| format!("reading results back failed: {e}"))?;
            Ok(view[..bytes as usize].to_vec())
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(seed: &mut u64) -> u32 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (*seed >> 32) as u32
    }

    /// The radix sort is a stable sort (known answer: std's stable sort)
    /// across several blocks, with many equal keys; the scan is a prefix
    /// sum across several levels.
    #[test]
    fn radix_sort_is_stable_and_scan_is_exclusive() {
        let Some(dev) = crate::test_device() else {
            return;
        };
        let k = Kernels::new(&dev);
        for (count, bits) in [(1usize, 4u32), (5000, 32), (70_001, 9)] {
            let mut seed = count as u64;
            let keys: Vec<u32> = (0..count)
                .map(|_| lcg(&mut seed) >> (32 - bits.min(32)) >> 3 << 3)
                .collect();
            let vals: Vec<u32> = (0..count as u32).collect();
            let kb = storage_init(&dev, "k", bytemuck::cast_slice(&keys));
            let vb = storage_init(&dev, "v", bytemuck::cast_slice(&vals));
            let tk = storage(&dev, "tk", 4 * count as u64);
            let tv = storage(&dev, "tv", 4 * count as u64);
            let mut enc = dev.device.create_command_encoder(&Default::default());
            k.sort(&dev, &mut enc, &kb, &vb, &tk, &tv, count as u32, bits);
            let back = read_back(
                &dev,
                enc,
                &[(&kb, 0, 4 * count as u64), (&vb, 0, 4 * count as u64)],
            )
            .unwrap();
            let mut want: Vec<(u32, u32)> = keys.iter().copied().zip(vals).collect();
            want.sort_by_key(|p| p.0);
            let got: Vec<(u32, u32)> = bytemuck::cast_slice::<u8, u32>(&back[0])
                .iter()
                .copied()
                .zip(bytemuck::cast_slice::<u8, u32>(&back[1]).iter().copied())
                .collect();
            assert!(got == want, "sort of {count} keys ({bits} bits) is wrong");
        }
        for count in [1usize, 256, 257, 70_000] {
            let data: Vec<u32> = (0..count as u32).map(|i| i % 7).collect();
            let b = storage_init(&dev, "s", bytemuck::cast_slice(&data));
            let mut enc = dev.device.create_command_encoder(&Default::default());
            k.scan(&dev, &mut enc, &b, count as u32);
            let back = read_back(&dev, enc, &[(&b, 0, 4 * count as u64)]).unwrap();
            let got: &[u32] = bytemuck::cast_slice(&back[0]);
            let mut acc = 0;
            for (i, &v) in data.iter().enumerate() {
                assert_eq!(got[i], acc, "scan of {count}: element {i}");
                acc += v;
            }
        }
    }
}
