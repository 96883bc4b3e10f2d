//! [`WgpuRasterizer`]: the render and its gradients on a wgpu device.
//!
//! Forward: upload the parameters (chunked so no buffer exceeds the
//! adapter's binding limit), project, radix-sort visible Gaussians by
//! depth, scan their tile counts (the only read-back before compositing is
//! the pair count, 4 bytes, to size the pair buffers), emit (tile,
//! Gaussian) pairs in depth order, stable-sort them by tile, find tile
//! ranges, composite, read the images and statistics back. Backward keeps
//! every forward buffer on the device (in [`WgpuContext`]) and reads back
//! only the parameter gradients.

use std::sync::Arc;

use urbangs_engine::camera::Camera;
use urbangs_engine::gaussians::Gaussians;
use urbangs_engine::image::ImageF32;
use urbangs_engine::raster::project::CameraF32;
use urbangs_engine::raster::{
    GaussianGrads, GaussianStats, OutputGrads, RasterError, Rasterizer, RenderOptions,
    RenderOutputs, TILE, check_backward_inputs, check_inputs,
};

use crate::device::GpuDevice;
use crate::kernels::{Kernels, read_back, storage, storage_init, uniform, uniform_bytes};

/// The wgpu engine on one device (pipelines compiled at construction;
/// clones share them).
#[derive(Clone)]
pub struct WgpuRasterizer {
    dev: GpuDevice,
    k: Arc<Kernels>,
    /// Caps Gaussians per parameter chunk (tests use it to exercise
    /// chunking without a multi-gigabyte scene).
    chunk_cap: usize,
}

impl std::fmt::Debug for WgpuRasterizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WgpuRasterizer")
            .field("device", &self.dev)
            .finish_non_exhaustive()
    }
}

/// Per-render constants (`Cam` in common.wgsl).
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct CamUniform {
    rot: [[f32; 4]; 3],
    trans_near: [f32; 4],
    center_grazing: [f32; 4],
    intr: [f32; 4],
    lims: [f32; 4],
    bg: [f32; 4],
    /// Width, height, tiles across, tiles down.
    pub dims: [u32; 4],
    cfg: [u32; 4],
}

impl CamUniform {
    /// A render of `n` Gaussians (`coeffs` stored, `sh_degree` active).
    pub fn new(
        camera: &Camera,
        options: &RenderOptions,
        n: usize,
        sh_degree: u32,
        coeffs: usize,
    ) -> CamUniform {
        let c = CameraF32::new(camera);
        let (w, h) = (c.width as usize, c.height as usize);
        let tiles = (w.div_ceil(TILE) as u32, h.div_ceil(TILE) as u32);
        CamUniform {
            rot: [0, 1, 2].map(|a| {
                let col = c.rot.col(a);
                [col.x, col.y, col.z, 0.0]
            }),
            trans_near: [c.trans.x, c.trans.y, c.trans.z, options.near],
            center_grazing: [c.center.x, c.center.y, c.center.z, options.grazing_cos],
            intr: [c.fx, c.fy, c.cx, c.cy],
            lims: [c.lim_x.0, c.lim_x.1, c.lim_y.0, c.lim_y.1],
            bg: [
                options.background[0],
                options.background[1],
                options.background[2],
                0.0,
            ],
            dims: [c.width, c.height, tiles.0, tiles.1],
            cfg: [
                n as u32,
                sh_degree,
                coeffs as u32,
                options.median_depth as u32,
            ],
        }
    }

    /// The same render without the per-Gaussian hit and significance
    /// counts (what training steps skip).
    pub fn without_stats(mut self) -> CamUniform {
        self.cfg[3] |= 2;
        self
    }
}

/// One chunk of Gaussians `[base, base + len)` and its packed parameters.
struct Chunk {
    base: usize,
    len: usize,
    params: wgpu::Buffer,
    uniform: wgpu::Buffer,
}

/// Device buffers of one forward pass, kept for its backward pass.
pub struct WgpuContext {
    n: usize,
    width: usize,
    height: usize,
    tiles: (u32, u32),
    coeffs: usize,
    cam: wgpu::Buffer,
    chunks: Vec<Chunk>,
    proj: wgpu::Buffer,
    rects: wgpu::Buffer,
    touched: wgpu::Buffer,
    tile_vals: wgpu::Buffer,
    ranges: wgpu::Buffer,
    state: wgpu::Buffer,
    last: wgpu::Buffer,
    pairs: u32,
}

impl WgpuContext {
    /// Number of (Gaussian, tile) pairs of this render.
    pub fn intersections(&self) -> usize {
        self.pairs as usize
    }
}

impl WgpuRasterizer {
    pub fn new(dev: GpuDevice) -> WgpuRasterizer {
        let k = Arc::new(Kernels::new(&dev));
        WgpuRasterizer {
            dev,
            k,
            chunk_cap: usize::MAX,
        }
    }

    /// At most `gaussians` per parameter chunk (the binding limit still
    /// applies).
    pub fn with_chunk_cap(mut self, gaussians: usize) -> WgpuRasterizer {
        self.chunk_cap = gaussians.max(1);
        self
    }

    pub fn device(&self) -> &GpuDevice {
        &self.dev
    }

    pub(crate) fn kernels(&self) -> Arc<Kernels> {
        self.k.clone()
    }

    /// A storage buffer of `bytes`, or a clear error when the adapter
    /// cannot bind that much at once.
    fn buffer(&self, name: &str, bytes: u64) -> Result<wgpu::Buffer, RasterError> {
        self.fits(name, bytes)?;
        Ok(storage(&self.dev, name, bytes))
    }

    fn fits(&self, name: &str, bytes: u64) -> Result<(), RasterError> {
        let limit = self.dev.max_binding();
        if bytes > limit {
            return Err(RasterError::Backend(format!(
                "buffer `{name}` needs {bytes} bytes but adapter `{}` binds at most {limit}; \
                 render fewer Gaussians or at a lower resolution, or use a larger GPU",
                self.dev.info.name
            )));
        }
        Ok(())
    }

    fn encoder(&self) -> wgpu::CommandEncoder {
        self.dev
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor::default())
    }
}

/// Gaussians per chunk so a chunk's packed parameters and gradients both
/// fit one binding.
fn chunk_len(max_binding: u64, coeffs: usize) -> usize {
    let per = ((13 + 3 * coeffs) * 4) as u64;
    (max_binding / per).clamp(1, u32::MAX as u64 / 16) as usize
}

/// Packs Gaussians `[base, base + len)` as the kernels read them.
fn pack_params(g: &Gaussians, base: usize, len: usize) -> Vec<f32> {
    let k3 = g.coeffs() * 3;
    let mut v = Vec::with_capacity(len * (11 + k3));
    v.extend_from_slice(&g.means[3 * base..3 * (base + len)]);
    v.extend_from_slice(&g.log_scales[3 * base..3 * (base + len)]);
    v.extend_from_slice(&g.quats[4 * base..4 * (base + len)]);
    v.extend_from_slice(&g.opacity_logits[base..base + len]);
    v.extend_from_slice(&g.sh[k3 * base..k3 * (base + len)]);
    v
}

fn words(bytes: &[u8]) -> Vec<u32> {
    bytemuck::pod_collect_to_vec(bytes)
}

fn floats(bytes: &[u8]) -> Vec<f32> {
    bytemuck::pod_collect_to_vec(bytes)
}

/// Bits needed to hold values `0..n`.
pub(crate) fn bits_for(n: u32) -> u32 {
    32 - n.saturating_sub(1).leading_zeros()
}

/// The forward's outputs from its read-back: the packed 9-float pixels
/// (rgb, alpha, depth, normal, median depth), then hits, significance and
/// radii per Gaussian.
fn render_outputs(back: &[Vec<u8>], (w, h): (usize, usize), median_depth: bool) -> RenderOutputs {
    let img = floats(&back[0]);
    let mut rgb = ImageF32::zeros(w, h, 3);
    let mut alpha = ImageF32::zeros(w, h, 1);
    let mut depth = ImageF32::zeros(w, h, 1);
    let mut normal = ImageF32::zeros(w, h, 3);
    let mut median = median_depth.then(|| ImageF32::zeros(w, h, 1));
    for (p, px) in img.chunks_exact(9).enumerate() {
        rgb.data[3 * p..3 * p + 3].copy_from_slice(&px[0..3]);
        alpha.data[p] = px[3];
        depth.data[p] = px[4];
        normal.data[3 * p..3 * p + 3].copy_from_slice(&px[5..8]);
        if let Some(m) = median.as_mut() {
            m.data[p] = px[8];
        }
    }
    RenderOutputs {
        rgb,
        alpha,
        depth,
        normal,
        median_depth: median,
        stats: GaussianStats {
            hits: words(&back[1]),
            significance: floats(&back[2]),
            radii: floats(&back[3]),
        },
    }
}

impl WgpuRasterizer {
    /// The model's parameters in chunks that each fit one storage binding.
    fn upload_chunks(&self, gaussians: &Gaussians, coeffs: usize) -> Vec<Chunk> {
        let dev = &self.dev;
        let n = gaussians.len();
        let per_chunk = chunk_len(dev.max_binding(), coeffs).min(self.chunk_cap);
        let mut chunks = Vec::new();
        let mut base = 0;
        while base < n {
            let len = per_chunk.min(n - base);
            let data = pack_params(gaussians, base, len);
            chunks.push(Chunk {
                base,
                len,
                params: storage_init(dev, "params", bytemuck::cast_slice(&data)),
                uniform: uniform(dev, &[base as u32, len as u32, 0, 0]),
            });
            base += len;
        }
        chunks
    }

    /// Projects every chunk into `out`: projected splats, tile rects,
    /// radii, depth keys, depth order and tiles touched.
    fn record_projection(
        &self,
        enc: &mut wgpu::CommandEncoder,
        cam: &wgpu::Buffer,
        chunks: &[Chunk],
        out: [&wgpu::Buffer; 6],
    ) {
        let [proj, rects, radii, keys, order, touched] = out;
        for ch in chunks {
            let bufs = [
                cam,
                &ch.uniform,
                &ch.params,
                proj,
                rects,
                radii,
                keys,
                order,
                touched,
            ];
            let groups = (ch.len as u32).div_ceil(256);
            self.k.project.run(&self.dev, enc, &bufs, groups);
        }
    }
}

impl Rasterizer for WgpuRasterizer {
    type Context = WgpuContext;

    fn forward(
        &self,
        gaussians: &Gaussians,
        camera: &Camera,
        options: &RenderOptions,
    ) -> Result<(RenderOutputs, WgpuContext), RasterError> {
        let sh_degree = check_inputs(gaussians, camera, options)?;
        let dev = &self.dev;
        let n = gaussians.len();
        if n >= u32::MAX as usize / 16 {
            return Err(RasterError::Backend(format!(
                "{n} Gaussians exceed the engine's 32-bit indexing"
            )));
        }
        let coeffs = gaussians.coeffs();
        let cu = CamUniform::new(camera, options, n, sh_degree, coeffs);
        let (w, h) = (
            camera.intrinsics.width as usize,
            camera.intrinsics.height as usize,
        );
        let tiles = (cu.dims[2], cu.dims[3]);
        let cam = uniform_bytes(dev, bytemuck::bytes_of(&cu));

        let chunks = self.upload_chunks(gaussians, coeffs);
        let n4 = 4 * n as u64;
        let proj = self.buffer("projected", 20 * n4)?;
        let rects = self.buffer("rects", 4 * n4)?;
        let radii = self.buffer("radii", n4)?;
        let depth_keys = self.buffer("depth keys", n4)?;
        let order = self.buffer("depth order", n4)?;
        let touched = self.buffer("tiles touched", n4)?;
        let tmp_k = self.buffer("sort scratch", n4)?;
        let tmp_v = self.buffer("sort scratch", n4)?;
        let offsets = self.buffer("pair offsets", n4 + 4)?;

        let mut enc = self.encoder();
        let projected = [&proj, &rects, &radii, &depth_keys, &order, &touched];
        self.record_projection(&mut enc, &cam, &chunks, projected);
        self.k.sort(
            dev,
            &mut enc,
            &depth_keys,
            &order,
            &tmp_k,
            &tmp_v,
            n as u32,
            32,
        );
        drop((tmp_k, tmp_v));
        // Bin kernels share one layout; pair buffers are not known yet.
        let dummy = storage(dev, "unused", 16);
        let zero = uniform(dev, &[0, 0, 0, 0]);
        self.k.gather.run(
            dev,
            &mut enc,
            &[
                &cam, &order, &touched, &rects, &offsets, &dummy, &dummy, &dummy, &zero,
            ],
            (n as u32 + 1).div_ceil(256),
        );
        self.k.scan(dev, &mut enc, &offsets, n as u32 + 1);
        let total = read_back(dev, enc, &[(&offsets, n4, 4)]).map_err(RasterError::Backend)?;
        let pairs = words(&total[0])[0];

        let m4 = 4 * pairs as u64;
        let tile_keys = self.buffer("tile keys", m4)?;
        let tile_vals = self.buffer("tile values", m4)?;
        let tmp_k = self.buffer("sort scratch", m4)?;
        let tmp_v = self.buffer("sort scratch", m4)?;
        let ntiles = tiles.0 * tiles.1;
        let ranges = self.buffer("tile ranges", 8 * ntiles as u64)?;
        let npix = (w * h) as u64;
        let state = self.buffer("pixel state", 32 * npix)?;
        let last = self.buffer("pixel last", 4 * npix)?;
        let hits = self.buffer("hits", n4)?;
        let sig = self.buffer("significance", n4)?;
        let images = self.buffer("images", 36 * npix)?;
        let count = uniform(dev, &[pairs, 0, 0, 0]);

        let mut enc = self.encoder();
        let bin_bufs = [
            &cam, &order, &touched, &rects, &offsets, &tile_keys, &tile_vals, &ranges, &count,
        ];
        self.k
            .emit
            .run(dev, &mut enc, &bin_bufs, (n as u32).div_ceil(256));
        self.k.sort(
            dev,
            &mut enc,
            &tile_keys,
            &tile_vals,
            &tmp_k,
            &tmp_v,
            pairs,
            bits_for(ntiles),
        );
        enc.clear_buffer(&ranges, 0, None);
        enc.clear_buffer(&hits, 0, None);
        enc.clear_buffer(&sig, 0, None);
        self.k
            .ranges
            .run(dev, &mut enc, &bin_bufs, pairs.div_ceil(256));
        self.k.raster_fwd.run_grid(
            dev,
            &mut enc,
            &[
                &cam, &proj, &rects, &tile_vals, &ranges, &state, &last, &hits, &sig, &images,
            ],
            tiles,
        );
        let back = read_back(
            dev,
            enc,
            &[
                (&images, 0, 36 * npix),
                (&hits, 0, n4),
                (&sig, 0, n4),
                (&radii, 0, n4),
            ],
        )
        .map_err(RasterError::Backend)?;
        Ok((
            render_outputs(&back, (w, h), options.median_depth),
            WgpuContext {
                n,
                width: w,
                height: h,
                tiles,
                coeffs,
                cam,
                chunks,
                proj,
                rects,
                touched,
                tile_vals,
                ranges,
                state,
                last,
                pairs,
            },
        ))
    }

    fn backward(
        &self,
        gaussians: &Gaussians,
        ctx: &WgpuContext,
        grads: &OutputGrads,
    ) -> Result<GaussianGrads, RasterError> {
        let (w, h) = (ctx.width, ctx.height);
        check_backward_inputs(gaussians, ctx.n, w, h, grads)?;
        let dev = &self.dev;
        // Upstream gradients per pixel: (rgb, alpha), (depth, normal).
        let mut gin = vec![0.0f32; 8 * w * h];
        for p in 0..w * h {
            let o = &mut gin[8 * p..8 * p + 8];
            if let Some(im) = &grads.rgb {
                o[0..3].copy_from_slice(&im.data[3 * p..3 * p + 3]);
            }
            if let Some(im) = &grads.alpha {
                o[3] = im.data[p];
            }
            if let Some(im) = &grads.depth {
                o[4] = im.data[p];
            }
            if let Some(im) = &grads.normal {
                o[5..8].copy_from_slice(&im.data[3 * p..3 * p + 3]);
            }
        }
        self.fits("upstream gradients", 32 * (w * h) as u64)?;
        let gin = storage_init(dev, "upstream gradients", bytemuck::cast_slice(&gin));
        let pgrad = self.buffer("projected gradients", 56 * ctx.n as u64)?;
        let mut enc = self.encoder();
        enc.clear_buffer(&pgrad, 0, None);
        self.k.raster_bwd.run_grid(
            dev,
            &mut enc,
            &[
                &ctx.cam,
                &ctx.proj,
                &ctx.rects,
                &ctx.tile_vals,
                &ctx.ranges,
                &ctx.state,
                &ctx.last,
                &gin,
                &pgrad,
            ],
            ctx.tiles,
        );
        let k3 = 3 * ctx.coeffs;
        let mut outs = Vec::with_capacity(ctx.chunks.len());
        for ch in &ctx.chunks {
            let out = storage(dev, "parameter gradients", (ch.len * (13 + k3) * 4) as u64);
            self.k.project_bwd.run(
                dev,
                &mut enc,
                &[
                    &ctx.cam,
                    &ch.uniform,
                    &ch.params,
                    &ctx.touched,
                    &pgrad,
                    &out,
                ],
                (ch.len as u32).div_ceil(256),
            );
            outs.push(out);
        }
        let regions: Vec<(&wgpu::Buffer, u64, u64)> = outs
            .iter()
            .zip(&ctx.chunks)
            .map(|(o, ch)| (o, 0, (ch.len * (13 + k3) * 4) as u64))
            .collect();
        let back = read_back(dev, enc, &regions).map_err(RasterError::Backend)?;
        let mut g = GaussianGrads::zeros_like(gaussians);
        for (bytes, ch) in back.iter().zip(&ctx.chunks) {
            let v = floats(bytes);
            let (b, l) = (ch.base, ch.len);
            g.means[3 * b..3 * (b + l)].copy_from_slice(&v[0..3 * l]);
            g.log_scales[3 * b..3 * (b + l)].copy_from_slice(&v[3 * l..6 * l]);
            g.quats[4 * b..4 * (b + l)].copy_from_slice(&v[6 * l..10 * l]);
            g.opacity_logits[b..b + l].copy_from_slice(&v[10 * l..11 * l]);
            g.means2d[2 * b..2 * (b + l)].copy_from_slice(&v[11 * l..13 * l]);
            g.sh[k3 * b..k3 * (b + l)].copy_from_slice(&v[13 * l..(13 + k3) * l]);
        }
        Ok(g)
    }
}
