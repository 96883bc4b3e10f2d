//! The CPU engine: runs projection, binning and per-tile compositing on
//! the rayon pool and reduces per-tile results per Gaussian in a fixed
//! order, so a render and its gradients are bit-identical run to run
//! (no float atomics; every sum has one order regardless of scheduling).

use rayon::prelude::*;

use super::bin::{Bins, TileGrid, bin, split_by_tiles};
use super::composite::{EntryStats, PixelGrad, PixelOut, RayParams, backward_tile, forward_tile};
use super::project::{
    CameraF32, ParamGradSlots, Projected, ProjectedGrad, project_one, project_one_backward,
};
use super::{
    GaussianGrads, GaussianStats, OutputGrads, RasterError, Rasterizer, RenderOptions,
    RenderOutputs, TILE, TILE_PIXELS, check_backward_inputs,
};
use crate::camera::Camera;
use crate::gaussians::Gaussians;
use crate::image::ImageF32;

/// The rayon CPU rasteriser (uses the current rayon pool).
#[derive(Clone, Copy, Debug, Default)]
pub struct CpuRasterizer;

/// What [`CpuRasterizer::backward`] needs from the forward pass.
#[derive(Clone, Debug)]
pub struct CpuContext {
    cam: CameraF32,
    rays: RayParams,
    grid: TileGrid,
    sh_degree: u32,
    background: [f32; 3],
    gaussians: usize,
    bins: Bins,
    /// Final per-pixel state, tile-major (`TILE_PIXELS` per tile).
    pixels: Vec<PixelOut>,
}

impl CpuContext {
    /// Number of (Gaussian, tile) pairs of this render.
    pub fn intersections(&self) -> usize {
        self.bins.entries.len()
    }

    /// Number of Gaussians that survived culling.
    pub fn visible(&self) -> usize {
        self.bins.ids.len()
    }
}

impl Rasterizer for CpuRasterizer {
    type Context = CpuContext;

    fn forward(
        &self,
        gaussians: &Gaussians,
        camera: &Camera,
        options: &RenderOptions,
    ) -> Result<(RenderOutputs, CpuContext), RasterError> {
        let sh_degree = super::check_inputs(gaussians, camera, options)?;
        let k = &camera.intrinsics;
        let cam = CameraF32::new(camera);
        let rays = RayParams {
            fx: cam.fx,
            fy: cam.fy,
            cx: cam.cx,
            cy: cam.cy,
            grazing_cos: options.grazing_cos,
            near: options.near,
        };
        let grid = TileGrid::new(k.width as usize, k.height as usize);
        let n = gaussians.len();

        let projected: Vec<Option<(Projected, f32)>> = (0..n)
            .into_par_iter()
            .with_min_len(1024)
            .map(|i| project_one(gaussians, i, &cam, sh_degree, options.near))
            .collect();
        let radii: Vec<f32> = projected
            .par_iter()
            .map(|p| p.map_or(0.0, |p| p.1))
            .collect();
        let projected: Vec<Option<Projected>> =
            projected.into_par_iter().map(|p| p.map(|p| p.0)).collect();
        let bins = bin(&projected, &grid);
        drop(projected);

        let mut pixels = vec![PixelOut::default(); grid.count() * TILE_PIXELS];
        let mut entry_stats = vec![EntryStats::default(); bins.entries.len()];
        {
            let stat_slices = split_by_tiles(&mut entry_stats, &bins.tile_offsets);
            pixels
                .par_chunks_mut(TILE_PIXELS)
                .zip(stat_slices)
                .enumerate()
                .for_each(|(t, (px, st))| {
                    let list = &bins.entries[bins.tile_offsets[t]..bins.tile_offsets[t + 1]];
                    forward_tile(
                        &grid,
                        t,
                        list,
                        &bins.sorted,
                        &rays,
                        options.median_depth,
                        px,
                        st,
                    );
                });
        }
        let stats = reduce_stats(&bins, &entry_stats, n, radii);
        let outputs = assemble(&grid, &pixels, options, stats);
        Ok((
            outputs,
            CpuContext {
                cam,
                rays,
                grid,
                sh_degree,
                background: options.background,
                gaussians: n,
                bins,
                pixels,
            },
        ))
    }

    fn backward(
        &self,
        gaussians: &Gaussians,
        ctx: &CpuContext,
        grads: &OutputGrads,
    ) -> Result<GaussianGrads, RasterError> {
        let (w, h) = (ctx.grid.width, ctx.grid.height);
        check_backward_inputs(gaussians, ctx.gaussians, w, h, grads)?;

        let bins = &ctx.bins;
        let mut entry_grads = vec![ProjectedGrad::default(); bins.entries.len()];
        {
            let slices = split_by_tiles(&mut entry_grads, &bins.tile_offsets);
            slices.into_par_iter().enumerate().for_each(|(t, eg)| {
                let px = &ctx.pixels[t * TILE_PIXELS..(t + 1) * TILE_PIXELS];
                let mut pg = [PixelGrad::default(); TILE_PIXELS];
                pixel_grads(ctx, t, px, grads, &mut pg);
                let list = &bins.entries[bins.tile_offsets[t]..bins.tile_offsets[t + 1]];
                backward_tile(&ctx.grid, t, list, &bins.sorted, &ctx.rays, px, &pg, eg);
            });
        }
        // Fixed-order reduction: each Gaussian sums its entries in tile order.
        let reduced: Vec<ProjectedGrad> = (0..bins.ids.len())
            .into_par_iter()
            .with_min_len(256)
            .map(|s| {
                let mut acc = ProjectedGrad::default();
                for &e in &bins.back[bins.gauss_offsets[s]..bins.gauss_offsets[s + 1]] {
                    acc.add(&entry_grads[e as usize]);
                }
                acc
            })
            .collect();
        drop(entry_grads);
        let mut rank = vec![u32::MAX; ctx.gaussians];
        for (s, &i) in bins.ids.iter().enumerate() {
            rank[i as usize] = s as u32;
        }

        let mut out = GaussianGrads::zeros_like(gaussians);
        let k3 = gaussians.coeffs() * 3;
        out.means
            .par_chunks_mut(3)
            .zip(out.log_scales.par_chunks_mut(3))
            .zip(out.quats.par_chunks_mut(4))
            .zip(out.opacity_logits.par_iter_mut())
            .zip(out.sh.par_chunks_mut(k3))
            .zip(out.means2d.par_chunks_mut(2))
            .enumerate()
            .with_min_len(256)
            .for_each(|(i, (((((m, ls), q), o), sh), m2))| {
                let r = rank[i];
                if r == u32::MAX {
                    return;
                }
                let pg = &reduced[r as usize];
                m2.copy_from_slice(&pg.mean2d);
                project_one_backward(
                    gaussians,
                    i,
                    &ctx.cam,
                    ctx.sh_degree,
                    pg,
                    ParamGradSlots {
                        mean: m,
                        log_scale: ls,
                        quat: q,
                        opacity_logit: o,
                        sh,
                    },
                );
            });
        Ok(out)
    }
}

/// Checks an upstream gradient image against the render size.
pub fn check_shape(
    name: &'static str,
    img: Option<&ImageF32>,
    w: usize,
    h: usize,
    c: usize,
) -> Result<(), RasterError> {
    match img {
        Some(im) if (im.width, im.height, im.channels) != (w, h, c) => {
            Err(RasterError::GradShape {
                name,
                got: (im.width, im.height, im.channels),
                want: (w, h, c),
            })
        }
        _ => Ok(()),
    }
}

/// Per-Gaussian statistics from per-entry ones, summed in tile order.
fn reduce_stats(bins: &Bins, entry: &[EntryStats], n: usize, radii: Vec<f32>) -> GaussianStats {
    let per_sorted: Vec<(u32, f32)> = (0..bins.ids.len())
        .into_par_iter()
        .with_min_len(256)
        .map(|s| {
            let (mut h, mut sig) = (0u32, 0.0f32);
            for &e in &bins.back[bins.gauss_offsets[s]..bins.gauss_offsets[s + 1]] {
                h += entry[e as usize].hits;
                sig += entry[e as usize].significance;
            }
            (h, sig)
        })
        .collect();
    let mut hits = vec![0u32; n];
    let mut significance = vec![0.0f32; n];
    for (s, &i) in bins.ids.iter().enumerate() {
        hits[i as usize] = per_sorted[s].0;
        significance[i as usize] = per_sorted[s].1;
    }
    GaussianStats {
        hits,
        significance,
        radii,
    }
}

/// Index of pixel `(x, y)` in the tile-major buffers.
#[inline]
fn tile_major(grid: &TileGrid, x: usize, y: usize) -> usize {
    let t = (y / TILE) * grid.tiles_x + x / TILE;
    t * TILE_PIXELS + (y % TILE) * TILE + x % TILE
}

/// Output images from the final per-pixel state.
fn assemble(
    grid: &TileGrid,
    pixels: &[PixelOut],
    options: &RenderOptions,
    stats: GaussianStats,
) -> RenderOutputs {
    let (w, h) = (grid.width, grid.height);
    let mut rgb = ImageF32::zeros(w, h, 3);
    let mut alpha = ImageF32::zeros(w, h, 1);
    let mut depth = ImageF32::zeros(w, h, 1);
    let mut normal = ImageF32::zeros(w, h, 3);
    let mut median = options.median_depth.then(|| ImageF32::zeros(w, h, 1));
    let bg = options.background;
    rgb.data
        .par_chunks_mut(3 * w)
        .zip(alpha.data.par_chunks_mut(w))
        .zip(depth.data.par_chunks_mut(w))
        .zip(normal.data.par_chunks_mut(3 * w))
        .enumerate()
        .for_each(|(y, (((rgb, a), d), nrm))| {
            for x in 0..w {
                let p = &pixels[tile_major(grid, x, y)];
                for ch in 0..3 {
                    rgb[3 * x + ch] = p.rgb[ch] + p.t_final * bg[ch];
                }
                a[x] = p.alpha;
                d[x] = if p.alpha > 0.0 {
                    p.depth_sum / p.alpha
                } else {
                    0.0
                };
                let len = norm3(p.normal_sum);
                if len > 0.0 {
                    for ch in 0..3 {
                        nrm[3 * x + ch] = p.normal_sum[ch] / len;
                    }
                }
            }
        });
    if let Some(m) = median.as_mut() {
        for y in 0..h {
            for x in 0..w {
                m.data[y * w + x] = pixels[tile_major(grid, x, y)].median;
            }
        }
    }
    RenderOutputs {
        rgb,
        alpha,
        depth,
        normal,
        median_depth: median,
        stats,
    }
}

#[inline]
fn norm3(v: [f32; 3]) -> f32 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// Converts upstream image gradients of tile `t` into gradients of the
/// per-pixel sums: `D̂ = Σwd / A` and `N̂ = Σwn / |Σwn|` are chained here so
/// the tile sweep only sees linear quantities.
fn pixel_grads(
    ctx: &CpuContext,
    t: usize,
    px: &[PixelOut],
    grads: &OutputGrads,
    out: &mut [PixelGrad; TILE_PIXELS],
) {
    let b = ctx.grid.bounds(t);
    let w = ctx.grid.width;
    let bg = ctx.background;
    for y in b[1]..=b[3] {
        for x in b[0]..=b[2] {
            let i = (y - b[1]) * TILE + (x - b[0]);
            let p = &px[i];
            let j = y * w + x;
            let mut g = PixelGrad::default();
            if let Some(im) = &grads.rgb {
                g.rgb.copy_from_slice(&im.data[3 * j..3 * j + 3]);
                g.t_final = g.rgb[0] * bg[0] + g.rgb[1] * bg[1] + g.rgb[2] * bg[2];
            }
            if let Some(im) = &grads.alpha {
                g.alpha = im.data[j];
            }
            if let Some(im) = &grads.depth
                && p.alpha > 0.0
            {
                let gd = im.data[j];
                let dhat = p.depth_sum / p.alpha;
                g.depth_sum = gd / p.alpha;
                g.alpha -= gd * dhat / p.alpha;
            }
            if let Some(im) = &grads.normal {
                let len = norm3(p.normal_sum);
                if len > 0.0 {
                    let gn = &im.data[3 * j..3 * j + 3];
                    let nh = p.normal_sum.map(|v| v / len);
                    let dot = nh[0] * gn[0] + nh[1] * gn[1] + nh[2] * gn[2];
                    for ch in 0..3 {
                        g.normal_sum[ch] = (gn[ch] - nh[ch] * dot) / len;
                    }
                }
            }
            out[i] = g;
        }
    }
}

impl CpuContext {
    /// Gaussian–pixel pairs inside the culling rectangles of this render's
    /// tile entries: the work compositing does (an upper bound, as early
    /// termination skips some).
    pub fn pixel_pairs(&self) -> u64 {
        let bins = &self.bins;
        (0..self.grid.count())
            .into_par_iter()
            .map(|t| {
                let b = self.grid.bounds(t);
                bins.entries[bins.tile_offsets[t]..bins.tile_offsets[t + 1]]
                    .iter()
                    .map(|&s| {
                        let r = bins.sorted[s as usize].rect;
                        let w = (r[2] as usize).min(b[2]) + 1 - (r[0] as usize).max(b[0]);
                        let h = (r[3] as usize).min(b[3]) + 1 - (r[1] as usize).max(b[1]);
                        (w * h) as u64
                    })
                    .sum::<u64>()
            })
            .sum()
    }
}
