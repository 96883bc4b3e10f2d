//! [`DeviceEngine`]: the device-resident training engine. Parameters, Adam
//! moments, densification statistics and frozen flags live in device
//! buffers (`model.rs`); a step renders, evaluates the objective
//! (`loss.rs`), back-propagates and updates (`optim.rs`) without the model,
//! the images or the gradients leaving the device. What crosses the bus in
//! a steady-state step: the per-step uniforms (camera, learning rates,
//! sizes that changed), the pair count the tile binning needs to size its
//! dispatches, and the loss sums and non-finite flags at the end — counted
//! by [`Link`]. Every buffer and bind group is made when the model, the
//! largest view or the pair capacity changes, never per step; views are
//! cached on the device within a byte budget.
//!
//! Density control runs on the device too (`densify.rs`: a few counts
//! cross the bus at a densification step). Pruning by mask downloads the
//! state, runs the CPU engine's code and uploads the result (the pruning
//! scorers read the host model anyway); visibility for them renders with
//! the wgpu rasteriser.

use std::borrow::Cow;
use std::collections::HashMap;
use std::sync::Arc;

use rand_chacha::ChaCha8Rng;
use urbangs_engine::camera::Camera;
use urbangs_engine::densify::{self, DensifyConfig, DensifyReport, Visibility};
use urbangs_engine::raster::{RasterError, RenderOptions};
use urbangs_engine::sagp::visibility::{VisibilityError, accumulate};
use urbangs_engine::train::engine::{StepInput, StepOutput, TrainState, TrainingEngine};
use urbangs_engine::train::trainer::TrainError;

use crate::densify::DensifyKernels;
use crate::device::GpuDevice;
use crate::kernels::{Kernels, storage};
use crate::link::{Link, Uniform};
use crate::loss::{DeviceLoss, LossKernels, LossSetup, SUMS_BYTES, VIEW_FLOATS, pack_view};
use crate::model::{DeviceModel, FLAG_WORDS};
use crate::optim::{DeviceOptim, OptimKernels, OptimStep, first_bad};
use crate::pooled::{Scan, Sort};
use crate::raster::{CamUniform, WgpuRasterizer, bits_for};

/// Default byte budget of the device view cache.
pub const VIEW_CACHE_BYTES: u64 = 1 << 30;

/// Per-Gaussian render buffers, the pixel buffers (the loss's among them)
/// and the (tile, Gaussian) pair buffers, with every bind group over them.
struct Frame {
    pixels: usize,
    tiles: usize,
    pairs: usize,
    cam: Uniform,
    chunk: Uniform,
    count: Uniform,
    offsets: wgpu::Buffer,
    loss: DeviceLoss,
    optim: DeviceOptim,
    depth_sort: Sort,
    offsets_scan: Scan,
    tile_sort: Sort,
    bg_project: wgpu::BindGroup,
    bg_bin: wgpu::BindGroup,
    bg_fwd: wgpu::BindGroup,
    bg_bwd: wgpu::BindGroup,
    bg_pbwd: wgpu::BindGroup,
    ranges: wgpu::Buffer,
    hits: wgpu::Buffer,
    sig: wgpu::Buffer,
    pgrad: wgpu::Buffer,
}

struct Pipelines {
    raster: Arc<Kernels>,
    loss: LossKernels,
    optim: OptimKernels,
    densify: DensifyKernels,
}

impl Frame {
    fn new(
        dev: &GpuDevice,
        k: &Pipelines,
        model: &DeviceModel,
        pixels: usize,
        tiles: usize,
        pairs: usize,
    ) -> Frame {
        let n = model.n.max(1) as u64;
        let s = |label: &str, bytes: u64| storage(dev, label, bytes);
        let proj = s("projected", 80 * n);
        let rects = s("rects", 16 * n);
        let radii = s("radii", 4 * n);
        let depth_keys = s("depth keys", 4 * n);
        let order = s("depth order", 4 * n);
        let touched = s("tiles touched", 4 * n);
        let tmp_k = s("sort scratch", 4 * n);
        let tmp_v = s("sort scratch", 4 * n);
        let offsets = s("pair offsets", 4 * n + 4);
        let hits = s("hits", 4 * n);
        let sig = s("significance", 4 * n);
        let pgrad = s("projected gradients", 56 * n);
        let p = pairs.max(1) as u64;
        let tile_keys = s("tile keys", 4 * p);
        let tile_vals = s("tile values", 4 * p);
        let ptmp_k = s("sort scratch", 4 * p);
        let ptmp_v = s("sort scratch", 4 * p);
        let ranges = s("tile ranges", 8 * tiles.max(1) as u64);
        let px = pixels.max(1) as u64;
        let state = s("pixel state", 32 * px);
        let last = s("pixel last", 4 * px);
        let loss = DeviceLoss::new(dev, &k.loss, pixels);
        let cam = Uniform::new(dev, std::mem::size_of::<CamUniform>() as u64);
        let chunk = Uniform::new(dev, 16);
        let count = Uniform::new(dev, 16);
        let kr = &k.raster;
        let bg_project = kr.project.bind(
            dev,
            &[
                &cam.buf,
                &chunk.buf,
                &model.params,
                &proj,
                &rects,
                &radii,
                &depth_keys,
                &order,
                &touched,
            ],
        );
        let bg_bin = kr.gather.bind(
            dev,
            &[
                &cam.buf, &order, &touched, &rects, &offsets, &tile_keys, &tile_vals, &ranges,
                &count.buf,
            ],
        );
        let bg_fwd = kr.raster_fwd.bind(
            dev,
            &[
                &cam.buf,
                &proj,
                &rects,
                &tile_vals,
                &ranges,
                &state,
                &last,
                &hits,
                &sig,
                &loss.images,
            ],
        );
        let bg_bwd = kr.raster_bwd.bind(
            dev,
            &[
                &cam.buf, &proj, &rects, &tile_vals, &ranges, &state, &last, &loss.gin, &pgrad,
            ],
        );
        let bg_pbwd = kr.project_bwd.bind(
            dev,
            &[
                &cam.buf,
                &chunk.buf,
                &model.params,
                &touched,
                &pgrad,
                &model.grads,
            ],
        );
        let depth_sort = Sort::new(dev, kr, &depth_keys, &order, &tmp_k, &tmp_v, model.n, 32);
        let offsets_scan = Scan::new(dev, kr, &offsets, model.n + 1);
        let tile_bits = bits_for(tiles.max(1) as u32);
        let tile_sort = Sort::new(
            dev, kr, &tile_keys, &tile_vals, &ptmp_k, &ptmp_v, pairs, tile_bits,
        );
        let optim = DeviceOptim::new(dev, &k.optim, &k.loss.reduce, model, &radii, loss.sums());
        Frame {
            pixels,
            tiles,
            pairs,
            cam,
            chunk,
            count,
            offsets,
            loss,
            optim,
            depth_sort,
            offsets_scan,
            tile_sort,
            bg_project,
            bg_bin,
            bg_fwd,
            bg_bwd,
            bg_pbwd,
            ranges,
            hits,
            sig,
            pgrad,
        }
    }
}

/// See the module documentation.
pub struct DeviceEngine {
    dev: GpuDevice,
    link: Link,
    k: Pipelines,
    raster: WgpuRasterizer,
    model: DeviceModel,
    frame: Frame,
    views: HashMap<usize, wgpu::Buffer>,
    view_bytes: u64,
    view_budget: u64,
    /// The step under way did one-off work (a view upload, new buffers).
    warm_up: bool,
    label: String,
}

fn backend(it: u64, view: &str, e: impl std::fmt::Display) -> TrainError {
    TrainError::Raster {
        iteration: it,
        view: view.to_string(),
        source: RasterError::Backend(e.to_string()),
    }
}

impl DeviceEngine {
    /// The engine on `raster`'s device, starting from `state`; views are
    /// cached up to `view_budget` bytes.
    pub fn new(
        raster: &WgpuRasterizer,
        state: TrainState,
        view_budget: u64,
    ) -> Result<DeviceEngine, TrainError> {
        let dev = raster.device().clone();
        let link = Link::new(dev.clone());
        let k = Pipelines {
            raster: raster.kernels(),
            loss: LossKernels::new(&dev),
            optim: OptimKernels::new(&dev),
            densify: DensifyKernels::new(&dev),
        };
        check_fits(&dev, &state)?;
        let model = DeviceModel::upload(&dev, &link, &state);
        let frame = Frame::new(&dev, &k, &model, 0, 0, 0);
        Ok(DeviceEngine {
            label: format!("wgpu device-resident ({})", dev.info.name),
            dev,
            link,
            k,
            raster: raster.clone(),
            model,
            frame,
            views: HashMap::new(),
            view_bytes: 0,
            view_budget,
            warm_up: false,
        })
    }

    /// Replaces the model (after host-side density control).
    fn reload(&mut self, state: &TrainState) -> Result<(), TrainError> {
        check_fits(&self.dev, state)?;
        self.model = DeviceModel::upload(&self.dev, &self.link, state);
        let f = &self.frame;
        self.frame = Frame::new(&self.dev, &self.k, &self.model, f.pixels, f.tiles, f.pairs);
        Ok(())
    }

    fn download(&self) -> Result<TrainState, TrainError> {
        self.model.download(&self.link).map_err(TrainError::Engine)
    }

    /// Puts the view's maps into the loss's view buffer; true when they had
    /// to come from the host.
    fn stage_view(
        &mut self,
        index: usize,
        view: &urbangs_engine::train::trainer::TrainView,
    ) -> bool {
        let bytes = (4 * VIEW_FLOATS * view.image.width * view.image.height) as u64;
        let mut enc = self.link.encoder();
        let uploaded = match self.views.get(&index) {
            Some(buf) => {
                enc.copy_buffer_to_buffer(buf, 0, &self.frame.loss.view, 0, bytes);
                false
            }
            None => {
                let packed = pack_view(view);
                if self.view_bytes + bytes <= self.view_budget {
                    let buf = storage(&self.dev, "cached view", bytes);
                    self.link.write(&buf, 0, bytemuck::cast_slice(&packed));
                    enc.copy_buffer_to_buffer(&buf, 0, &self.frame.loss.view, 0, bytes);
                    self.views.insert(index, buf);
                    self.view_bytes += bytes;
                } else {
                    self.link
                        .write(&self.frame.loss.view, 0, bytemuck::cast_slice(&packed));
                }
                true
            }
        };
        self.link.submit(enc);
        uploaded
    }
}

/// The device engine binds every per-Gaussian buffer whole (chunking them
/// is not done yet): refuse models that would not fit one binding.
fn check_fits(dev: &GpuDevice, state: &TrainState) -> Result<(), TrainError> {
    let n = state.model.len();
    let k3 = state.model.coeffs() * 3;
    let biggest = (4 * n * (13 + k3)).max(80 * n) as u64;
    let limit = dev.max_binding();
    if biggest > limit || n >= u32::MAX as usize / 16 {
        return Err(TrainError::Engine(format!(
            "{n} Gaussians need {biggest}-byte buffers but adapter `{}` binds at most {limit}; \
             the device-resident engine does not chunk per-Gaussian buffers yet — use fewer \
             Gaussians (max_gaussians) or the CPU engine",
            dev.info.name
        )));
    }
    Ok(())
}

/// The device kernels index pixels with 16-bit image sides.
fn check_image_size(
    iteration: u64,
    view: &urbangs_engine::train::trainer::TrainView,
) -> Result<(), TrainError> {
    let k = &view.camera.intrinsics;
    if k.width == 0 || k.height == 0 || k.width > 65535 || k.height > 65535 {
        return Err(TrainError::Raster {
            iteration,
            view: view.name.clone(),
            source: RasterError::ImageSize {
                width: k.width,
                height: k.height,
            },
        });
    }
    Ok(())
}

impl TrainingEngine for DeviceEngine {
    fn describe(&self) -> String {
        self.label.clone()
    }

    fn len(&self) -> usize {
        self.model.n
    }

    fn sh_degree(&self) -> u32 {
        self.model.sh_degree
    }

    fn step(&mut self, input: &StepInput) -> Result<StepOutput, TrainError> {
        let it = input.iteration;
        let view = input.view;
        let setup = LossSetup::for_view(&input.loss, view, input.geometry).map_err(|source| {
            TrainError::Loss {
                iteration: it,
                view: view.name.clone(),
                source,
            }
        })?;
        let cam = &view.camera;
        let k = &cam.intrinsics;
        check_image_size(it, view)?;
        let n = self.model.n;
        let coeffs = self.model.k3 / 3;
        let sh_degree = input.options.sh_degree.unwrap_or(self.model.sh_degree);
        let cu = CamUniform::new(cam, &input.options, n, sh_degree, coeffs).without_stats();
        let pixels = setup.pixels();
        let tiles = (cu.dims[2] * cu.dims[3]) as usize;
        if pixels > self.frame.pixels || tiles > self.frame.tiles {
            let f = &self.frame;
            let (px, tl) = (pixels.max(f.pixels), tiles.max(f.tiles));
            self.frame = Frame::new(&self.dev, &self.k, &self.model, px, tl, f.pairs);
            self.warm_up = true;
        }
        if self.stage_view(input.view_index, view) {
            self.warm_up = true;
        }

        // Project, sort by depth, count tile pairs.
        let f = &self.frame;
        let kr = &self.k.raster;
        let link = &self.link;
        f.cam.set(link, bytemuck::bytes_of(&cu));
        f.chunk
            .set(link, bytemuck::cast_slice(&[0u32, n as u32, 0, 0]));
        let groups = (n as u32).div_ceil(256);
        let mut enc = link.encoder();
        kr.project.dispatch(&mut enc, &f.bg_project, groups);
        f.depth_sort.record(link, kr, &mut enc, n as u32, 32);
        kr.gather
            .dispatch(&mut enc, &f.bg_bin, (n as u32 + 1).div_ceil(256));
        f.offsets_scan.record(link, kr, &mut enc, n as u32 + 1);
        let back = link
            .read(enc, &[(&f.offsets, 4 * n as u64, 4)])
            .map_err(|e| backend(it, &view.name, e))?;
        let pairs = bytemuck::pod_read_unaligned::<u32>(&back[0]) as usize;
        if pairs > self.frame.pairs {
            let f = &self.frame;
            let grown = (pairs + pairs / 2).max(1024);
            self.frame = Frame::new(&self.dev, &self.k, &self.model, f.pixels, f.tiles, grown);
            self.warm_up = true;
            // A new frame has a new (empty) view buffer: stage the view
            // again from its cache and start over (nothing was updated).
            return self.step(input);
        }

        // Bin, composite, objective, backward, optimiser.
        let f = &self.frame;
        let link = &self.link;
        let model = &self.model;
        f.count
            .set(link, bytemuck::cast_slice(&[pairs as u32, 0, 0, 0]));
        let mut enc = link.encoder();
        kr.emit.dispatch(&mut enc, &f.bg_bin, groups);
        f.tile_sort
            .record(link, kr, &mut enc, pairs as u32, bits_for(tiles as u32));
        enc.clear_buffer(&f.ranges, 0, None);
        enc.clear_buffer(&f.hits, 0, None);
        enc.clear_buffer(&f.sig, 0, None);
        kr.ranges
            .dispatch(&mut enc, &f.bg_bin, (pairs as u32).div_ceil(256));
        let grid = (cu.dims[2], cu.dims[3]);
        kr.raster_fwd.dispatch_grid(&mut enc, &f.bg_fwd, grid);
        f.loss.record(link, &self.k.loss, &mut enc, &setup);
        enc.clear_buffer(&f.pgrad, 0, None);
        kr.raster_bwd.dispatch_grid(&mut enc, &f.bg_bwd, grid);
        kr.project_bwd.dispatch(&mut enc, &f.bg_pbwd, groups);
        let flatten = setup.active.flatten.then_some(input.loss.flatten);
        let step = OptimStep {
            rates: input.rates,
            flatten,
            gather: input.gather,
            width: k.width,
            height: k.height,
        };
        f.optim.record_step(
            link,
            &self.k.optim,
            &self.k.loss.reduce,
            &mut enc,
            model,
            &step,
        );
        let back = link
            .read(
                enc,
                &[
                    (f.loss.sums(), 0, SUMS_BYTES),
                    (&model.flags, 0, 4 * FLAG_WORDS as u64),
                    (f.optim.flatten_sum(), 0, 4),
                ],
            )
            .map_err(|e| backend(it, &view.name, e))?;
        let sums: Vec<f32> = bytemuck::pod_collect_to_vec(&back[0]);
        let flags: Vec<u32> = bytemuck::pod_collect_to_vec(&back[1]);
        let flat_sum = bytemuck::pod_read_unaligned::<f32>(&back[2]) as f64;
        let terms = setup.terms(&sums, flatten.map(|_| flat_sum / n as f64));
        if !terms.total.is_finite() {
            return Err(TrainError::NonFiniteLoss {
                iteration: it,
                view: view.name.clone(),
                value: terms.total,
            });
        }
        let bad = first_bad(&flags, model.k3);
        // A step whose update ran counts as taken, even when it produced a
        // non-finite parameter.
        if bad.as_ref().is_none_or(|b| !b.gradient) {
            self.model.adam.step += 1;
        }
        if let Some(bad) = bad {
            return Err(TrainError::NonFinite {
                iteration: it,
                view: view.name.clone(),
                what: if bad.gradient {
                    "gradient"
                } else {
                    "parameter after the update"
                },
                group: bad.group.name(),
                gaussian: bad.gaussian,
            });
        }
        let psnr = input
            .want_psnr
            .then(|| urbangs_engine::metrics::psnr::psnr_from_mse(setup.mse(&sums).max(1e-12)));
        Ok(StepOutput {
            terms,
            active: setup.active,
            psnr,
            warm_up: std::mem::take(&mut self.warm_up),
        })
    }

    fn densify_and_prune(
        &mut self,
        cfg: &DensifyConfig,
        extent: f32,
        prune_big: bool,
        rng: &mut ChaCha8Rng,
    ) -> Result<DensifyReport, TrainError> {
        if cfg.split_samples != 2 {
            // The device kernels split into two samples, as 3DGS does;
            // other counts take the CPU engine's path through the host.
            let mut s = self.download()?;
            let report = s.densify_and_prune(cfg, extent, prune_big, rng);
            self.reload(&s)?;
            return Ok(report);
        }
        let (model, report) = crate::densify::densify_and_prune(
            &self.dev,
            &self.link,
            &self.k.raster,
            &self.k.densify,
            &self.model,
            cfg,
            extent,
            prune_big,
            rng,
        )
        .map_err(TrainError::Engine)?;
        self.model = model;
        let f = &self.frame;
        self.frame = Frame::new(&self.dev, &self.k, &self.model, f.pixels, f.tiles, f.pairs);
        Ok(report)
    }

    fn reset_opacity(&mut self, max_opacity: f32) -> Result<(), TrainError> {
        let mut enc = self.link.encoder();
        self.frame.optim.record_reset(
            &self.link,
            &self.k.optim,
            &mut enc,
            &self.model,
            max_opacity,
        );
        self.link.submit(enc);
        Ok(())
    }

    fn visibility(
        &mut self,
        cameras: &[&Camera],
        options: &RenderOptions,
    ) -> Result<Visibility, VisibilityError> {
        let s = self.download().map_err(|e| VisibilityError {
            index: 0,
            source: RasterError::Backend(e.to_string()),
        })?;
        accumulate(&self.raster, &s.model, cameras, options, |_, _| {})
    }

    fn prune(&mut self, keep: &[bool]) -> Result<usize, TrainError> {
        if keep.iter().all(|&k| k) {
            return Ok(0);
        }
        let mut s = self.download()?;
        let removed = densify::remove(
            &mut s.model,
            &mut s.adam,
            &mut s.stats,
            Some(&mut s.frozen),
            keep,
        );
        self.reload(&s)?;
        Ok(removed)
    }

    fn state(&self) -> Result<Cow<'_, TrainState>, TrainError> {
        Ok(Cow::Owned(self.download()?))
    }

    fn transferred_bytes(&self) -> Option<u64> {
        Some(self.link.bytes())
    }
}
