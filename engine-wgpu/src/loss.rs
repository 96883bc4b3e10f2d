//! The training objective on the device (`loss.wgsl`, `select.wgsl`,
//! `reduce.wgsl`): the photometric loss, `L_n`, `L_dn` and `w_d·L_id` with
//! their gradients with respect to the rendered maps, written straight into
//! the upstream-gradient buffer the backward compositing reads, and the
//! column sums the host turns into [`LossTerms`]. Which terms run is
//! [`ActiveTerms::plan`], the CPU objective's own rule; the flattening term
//! lives per Gaussian in the optimiser kernel (`adam.wgsl`).
//!
//! [`DeviceLoss`] owns its buffers (sized for a pixel capacity) and bind
//! groups, so evaluating it creates nothing; [`evaluate`] runs it once on
//! host maps, which is how the parity tests compare it with
//! `urbangs_engine::loss::objective::evaluate`.

use urbangs_engine::camera::Intrinsics;
use urbangs_engine::image::ImageF32;
use urbangs_engine::loss::objective::{
    ActiveTerms, LossConfig, LossError, LossInputs, LossOutput, LossTerms, check_shape,
};
use urbangs_engine::loss::ssim::{RADIUS, SsimConvention, SsimError, gaussian_taps};
use urbangs_engine::train::trainer::TrainView;

use crate::device::GpuDevice;
use crate::kernels::{B, Kernel, storage};
use crate::link::{Link, Uniform};

/// Floats per pixel of the rendered maps (raster_fwd's `images`): rgb,
/// alpha, depth, normal, median depth.
pub const IMAGE_FLOATS: usize = 9;
/// Floats per pixel of a view on the device: target rgb, mask, prior
/// inverse depth, prior normal.
pub const VIEW_FLOATS: usize = 8;
/// Floats per pixel of the upstream gradients: rgb, alpha, depth, normal.
pub const GRAD_FLOATS: usize = 8;
/// Columns of the per-pixel loss values (`VALS` in loss.wgsl).
const VALS: usize = 9;
const GEO: usize = 10;

/// The loss pipelines, compiled once per device.
pub(crate) struct LossKernels {
    ssim_h: Kernel,
    ssim_v: Kernel,
    ssim_bh: Kernel,
    ssim_bv: Kernel,
    geo_local: Kernel,
    geo_grad: Kernel,
    sel_init: Kernel,
    sel_hist: Kernel,
    sel_pick: Kernel,
    pub reduce: Kernel,
}

impl LossKernels {
    pub fn new(dev: &GpuDevice) -> LossKernels {
        use B::*;
        let loss = &format!(
            "{}\n{}",
            crate::constants::loss(),
            include_str!("shaders/loss.wgsl")
        );
        let sel = include_str!("shaders/select.wgsl");
        let reduce = include_str!("shaders/reduce.wgsl");
        let lb = [
            Uniform, Read, Read, Write, Write, Write, Write, Write, Write, Read, Read,
        ];
        let sb = [Uniform, Read, Write, Read];
        LossKernels {
            ssim_h: Kernel::new(dev, loss, "ssim_h", &lb),
            ssim_v: Kernel::new(dev, loss, "ssim_v", &lb),
            ssim_bh: Kernel::new(dev, loss, "ssim_bh", &lb),
            ssim_bv: Kernel::new(dev, loss, "ssim_bv", &lb),
            geo_local: Kernel::new(dev, loss, "geo_local", &lb),
            geo_grad: Kernel::new(dev, loss, "geo_grad", &lb),
            sel_init: Kernel::new(dev, sel, "sel_init", &sb),
            sel_hist: Kernel::new(dev, sel, "sel_hist", &sb),
            sel_pick: Kernel::new(dev, sel, "sel_pick", &sb),
            reduce: Kernel::new(dev, reduce, "reduce_cols", &[Uniform, Read, Write]),
        }
    }
}

/// Column sums of a table on the device: one `reduce_cols` level per
/// factor of 256 rows, buffers and bind groups made once for a row
/// capacity; the last level's buffer holds the sums.
pub(crate) struct Reducer {
    cols: usize,
    levels: Vec<(Uniform, wgpu::Buffer, wgpu::BindGroup)>,
}

impl Reducer {
    pub fn new(
        dev: &GpuDevice,
        k: &Kernel,
        src: &wgpu::Buffer,
        rows: usize,
        cols: usize,
    ) -> Reducer {
        let mut levels: Vec<(Uniform, wgpu::Buffer, wgpu::BindGroup)> = Vec::new();
        let mut rows = rows.max(1);
        loop {
            let groups = rows.div_ceil(256);
            let u = Uniform::new(dev, 16);
            let out = storage(dev, "column sums", (groups * cols * 4) as u64);
            let input = levels.last().map_or(src, |l| &l.1);
            let bg = k.bind(dev, &[&u.buf, input, &out]);
            levels.push((u, out, bg));
            if groups == 1 {
                break;
            }
            rows = groups;
        }
        Reducer { cols, levels }
    }

    /// Sums the first `rows` rows.
    pub fn record(&self, link: &Link, k: &Kernel, enc: &mut wgpu::CommandEncoder, rows: usize) {
        let mut rows = rows as u32;
        for (u, _, bg) in &self.levels {
            let groups = rows.div_ceil(256).max(1);
            u.set(
                link,
                bytemuck::cast_slice(&[rows, self.cols as u32, groups, 0]),
            );
            k.dispatch(enc, bg, groups);
            rows = groups;
        }
    }

    /// The `cols` sums after [`Reducer::record`].
    pub fn out(&self) -> &wgpu::Buffer {
        &self.levels.last().expect("at least one level").1
    }
}

/// `LossParams` of loss.wgsl.
#[repr(C)]
#[derive(Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    dims: [u32; 4],
    region: [u32; 4],
    intr: [f32; 4],
    weights: [f32; 4],
    conf: [f32; 4],
    norm: [f32; 4],
    taps: [f32; 12],
}

const HAS_NORMAL_PRIOR: u32 = 1;
const HAS_INV_PRIOR: u32 = 2;
const HAS_MASK: u32 = 4;
const NORMAL_ON: u32 = 8;
const DNORMAL_ON: u32 = 16;
const INV_DEPTH_ON: u32 = 32;
const CONFIDENCE_ON: u32 = 64;
const SSIM_ON: u32 = 128;

/// One evaluation's settings: the objective's weights, which terms run,
/// and the view's size, intrinsics and what it carries.
#[derive(Clone, Copy, Debug)]
pub struct LossSetup {
    pub cfg: LossConfig,
    pub active: ActiveTerms,
    pub intrinsics: Intrinsics,
    pub has_mask: bool,
    pub has_normal_prior: bool,
    pub has_inv_prior: bool,
    /// Factor on `L_id` and its gradient (`InvDepthUnits::scale` of the view).
    pub inv_depth_scale: f32,
}

impl LossSetup {
    /// The setup for `view` (shapes checked as the CPU objective checks
    /// them); `geometry` says whether the geometry terms are on.
    pub fn for_view(
        cfg: &LossConfig,
        view: &TrainView,
        geometry: bool,
    ) -> Result<LossSetup, LossError> {
        check_view(view)?;
        let setup = LossSetup {
            cfg: *cfg,
            active: ActiveTerms::plan(
                cfg,
                view.prior_normal.is_some(),
                view.prior_inv_depth.is_some(),
                geometry,
                true,
            ),
            intrinsics: view.camera.intrinsics,
            has_mask: view.mask.is_some(),
            has_normal_prior: view.prior_normal.is_some(),
            has_inv_prior: view.prior_inv_depth.is_some(),
            inv_depth_scale: view.prior_inv_depth.as_ref().map_or(1.0, |d| {
                cfg.inv_depth_units.scale(&d.data, view.mask.as_deref())
            }),
        };
        setup.region()?;
        Ok(setup)
    }

    pub fn width(&self) -> usize {
        self.intrinsics.width as usize
    }

    pub fn height(&self) -> usize {
        self.intrinsics.height as usize
    }

    pub fn pixels(&self) -> usize {
        self.width() * self.height()
    }

    /// The SSIM map's region `(x0, x1, y0, y1)`.
    fn region(&self) -> Result<(usize, usize, usize, usize), LossError> {
        let (w, h) = (self.width(), self.height());
        let conv = self.cfg.ssim;
        if conv == SsimConvention::ZeroPadSame {
            return Ok((0, w, 0, h));
        }
        if w < 2 * RADIUS + 1 || h < 2 * RADIUS + 1 {
            return Err(LossError::Ssim(SsimError::TooSmall {
                convention: conv,
                width: w,
                height: h,
            }));
        }
        Ok((RADIUS, w - RADIUS, RADIUS, h - RADIUS))
    }

    fn params(&self) -> Params {
        let (x0, x1, y0, y1) = self.region().expect("checked in for_view");
        let a = &self.active;
        let mut flags = 0;
        for (on, bit) in [
            (self.has_normal_prior, HAS_NORMAL_PRIOR),
            (self.has_inv_prior, HAS_INV_PRIOR),
            (self.has_mask, HAS_MASK),
            (a.normal, NORMAL_ON),
            (a.dnormal.is_some(), DNORMAL_ON),
            (a.inv_depth, INV_DEPTH_ON),
            (a.confidence, CONFIDENCE_ON),
            (self.cfg.lambda_dssim > 0.0, SSIM_ON),
        ] {
            if on {
                flags |= bit;
            }
        }
        let k = &self.intrinsics;
        let n = self.pixels();
        let mut taps = [0.0f32; 12];
        taps[..2 * RADIUS + 1].copy_from_slice(&gaussian_taps());
        let c = &self.cfg;
        Params {
            dims: [k.width, k.height, n as u32, flags],
            region: [x0 as u32, x1 as u32, y0 as u32, y1 as u32],
            intr: [k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32],
            weights: [c.lambda_dssim, c.normal, c.dnormal, c.inv_depth],
            conf: [
                c.confidence.gamma,
                c.confidence.tau,
                c.min_alpha,
                self.inv_depth_scale,
            ],
            // As loss::l1 and loss::ssim compute them.
            norm: [
                1.0 / (3 * n) as f32,
                (1.0 / self.region_values() as f64) as f32,
                c.confidence.min_slope,
                0.0,
            ],
            taps,
        }
    }

    /// Values the SSIM mean runs over.
    fn region_values(&self) -> usize {
        let (x0, x1, y0, y1) = self.region().expect("checked in for_view");
        (x1 - x0) * (y1 - y0) * 3
    }

    /// The terms from the device's column sums (`flatten`: the mean
    /// smallest scale when that term ran), in the CPU objective's order.
    pub fn terms(&self, sums: &[f32], flatten: Option<f64>) -> LossTerms {
        let c = &self.cfg;
        let a = &self.active;
        let mean = |value: f32, count: f32| {
            if count > 0.0 {
                value as f64 / count as f64
            } else {
                0.0
            }
        };
        let lam = c.lambda_dssim;
        let l1 = sums[0] as f64 / (3 * self.pixels()) as f64;
        let ssim = if lam > 0.0 {
            sums[1] as f64 / self.region_values() as f64
        } else {
            f64::NAN
        };
        let mut t = LossTerms {
            l1,
            ssim,
            rgb: (1.0 - lam as f64) * l1
                + if lam > 0.0 {
                    lam as f64 * (1.0 - ssim)
                } else {
                    0.0
                },
            ..LossTerms::default()
        };
        t.total = t.rgb;
        if a.normal {
            t.normal = mean(sums[3], sums[4]);
            t.total += c.normal as f64 * t.normal;
        }
        if a.dnormal.is_some() {
            t.dnormal = mean(sums[5], sums[6]);
            t.total += c.dnormal as f64 * t.dnormal;
        }
        if a.inv_depth {
            t.inv_depth = self.inv_depth_scale as f64 * mean(sums[7], sums[8]);
            t.total += c.inv_depth as f64 * t.inv_depth;
        }
        if let Some(f) = flatten {
            t.flatten = f;
            t.total += c.flatten as f64 * f;
        }
        t
    }

    /// Mean squared error of the rendering from the sums.
    pub fn mse(&self, sums: &[f32]) -> f64 {
        sums[2] as f64 / (3 * self.pixels()) as f64
    }
}

/// The shape checks of the CPU objective on what a view brings.
pub fn check_view(view: &TrainView) -> Result<(), LossError> {
    let k = &view.camera.intrinsics;
    let (w, h) = (k.width as usize, k.height as usize);
    check_shape("target image", &view.image, w, h, 3)?;
    if let Some(m) = &view.mask
        && m.len() != w * h
    {
        return Err(LossError::Shape {
            name: "mask",
            got: (m.len(), 1, 1),
            want: (w, h, 1),
        });
    }
    if let Some(n) = &view.prior_normal {
        check_shape("normal prior", n, w, h, 3)?;
    }
    if let Some(d) = &view.prior_inv_depth {
        check_shape("inverse-depth prior", d, w, h, 1)?;
    }
    Ok(())
}

/// A view in the device layout ([`VIEW_FLOATS`] per pixel); absent parts
/// are zero (the setup's flags say they are absent).
pub fn pack_view(view: &TrainView) -> Vec<f32> {
    let n = view.image.width * view.image.height;
    let mut v = vec![0.0f32; VIEW_FLOATS * n];
    for p in 0..n {
        let o = &mut v[VIEW_FLOATS * p..VIEW_FLOATS * (p + 1)];
        o[0..3].copy_from_slice(&view.image.data[3 * p..3 * p + 3]);
        o[3] = view.mask.as_ref().is_none_or(|m| m[p]) as u8 as f32;
        if let Some(d) = &view.prior_inv_depth {
            o[4] = d.data[p];
        }
        if let Some(nrm) = &view.prior_normal {
            o[5..8].copy_from_slice(&nrm.data[3 * p..3 * p + 3]);
        }
    }
    v
}

/// The objective's buffers on the device for up to `capacity` pixels.
pub struct DeviceLoss {
    capacity: usize,
    /// Rendered maps, [`IMAGE_FLOATS`] per pixel (the forward pass writes
    /// them here).
    pub images: wgpu::Buffer,
    /// The current view, [`VIEW_FLOATS`] per pixel.
    pub view: wgpu::Buffer,
    /// Upstream gradients, [`GRAD_FLOATS`] per pixel (the backward pass
    /// reads them).
    pub gin: wgpu::Buffer,
    params: Uniform,
    keys: Uniform,
    counts: Reducer,
    sums: Reducer,
    bg: wgpu::BindGroup,
    bg_sel: wgpu::BindGroup,
    _scratch: Vec<wgpu::Buffer>,
}

impl DeviceLoss {
    pub(crate) fn new(dev: &GpuDevice, k: &LossKernels, capacity: usize) -> DeviceLoss {
        let n = capacity.max(1) as u64;
        let images = storage(dev, "rendered maps", 4 * IMAGE_FLOATS as u64 * n);
        let view = storage(dev, "view", 4 * VIEW_FLOATS as u64 * n);
        let gin = storage(dev, "upstream gradients", 4 * GRAD_FLOATS as u64 * n);
        let tmp = storage(dev, "ssim moments", 4 * 15 * n);
        let part = storage(dev, "ssim partials", 4 * 9 * n);
        let geo = storage(dev, "geometry terms", 4 * GEO as u64 * n);
        let vals = storage(dev, "loss values", 4 * VALS as u64 * n);
        let mkeys = storage(dev, "median keys", 4 * n);
        let sel = storage(dev, "median select", 4 * 260);
        let params = Uniform::new(dev, std::mem::size_of::<Params>() as u64);
        let keys = Uniform::new(dev, 16);
        let counts = Reducer::new(dev, &k.reduce, &vals, capacity, VALS);
        let sums = Reducer::new(dev, &k.reduce, &vals, capacity, VALS);
        let bg = k.ssim_h.bind(
            dev,
            &[
                &params.buf,
                &images,
                &view,
                &tmp,
                &part,
                &geo,
                &vals,
                &gin,
                &mkeys,
                &sel,
                counts.out(),
            ],
        );
        let bg_sel = k
            .sel_hist
            .bind(dev, &[&keys.buf, &mkeys, &sel, counts.out()]);
        DeviceLoss {
            capacity,
            images,
            view,
            gin,
            params,
            keys,
            counts,
            sums,
            bg,
            bg_sel,
            _scratch: vec![tmp, part, geo, vals, mkeys, sel],
        }
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Records one evaluation on the maps in `images` and the view in
    /// `view`; afterwards `gin` holds the gradients and [`DeviceLoss::sums`]
    /// the `VALS` column sums.
    pub(crate) fn record(
        &self,
        link: &Link,
        k: &LossKernels,
        enc: &mut wgpu::CommandEncoder,
        setup: &LossSetup,
    ) {
        let n = setup.pixels();
        assert!(
            n <= self.capacity,
            "loss buffers hold {} pixels, not {n}",
            self.capacity
        );
        self.params.set(link, bytemuck::bytes_of(&setup.params()));
        let groups = (n as u32).div_ceil(256);
        for kernel in [&k.ssim_h, &k.ssim_v, &k.ssim_bh, &k.ssim_bv] {
            kernel.dispatch(enc, &self.bg, groups);
        }
        if setup.active.geometry() {
            k.geo_local.dispatch(enc, &self.bg, groups);
            self.counts.record(link, &k.reduce, enc, n);
            if setup.active.confidence {
                self.keys
                    .set(link, bytemuck::cast_slice(&[n as u32, 0, 0, 0]));
                k.sel_init.dispatch(enc, &self.bg_sel, 1);
                for _ in 0..4 {
                    k.sel_hist.dispatch(enc, &self.bg_sel, groups);
                    k.sel_pick.dispatch(enc, &self.bg_sel, 1);
                }
            }
            k.geo_grad.dispatch(enc, &self.bg, groups);
        }
        self.sums.record(link, &k.reduce, enc, n);
    }

    /// The `VALS` column sums after `DeviceLoss::record`.
    pub fn sums(&self) -> &wgpu::Buffer {
        self.sums.out()
    }
}

/// Bytes of the column sums a host reads back.
pub const SUMS_BYTES: u64 = 4 * VALS as u64;

/// Why [`evaluate`] failed.
#[derive(Debug, thiserror::Error)]
pub enum EvaluateError {
    #[error(transparent)]
    Loss(#[from] LossError),
    #[error("device: {0}")]
    Device(String),
}

/// The objective of [`LossInputs`] evaluated on the device (the flattening
/// term excepted: it is the optimiser kernel's), as a [`LossOutput`]
/// without the confidence map. What the parity tests compare with the CPU
/// objective; training uses [`DeviceLoss`] on device-resident maps.
pub fn evaluate(
    dev: &GpuDevice,
    cfg: &LossConfig,
    inp: &LossInputs,
) -> Result<LossOutput, EvaluateError> {
    let (w, h) = (inp.rgb.width, inp.rgb.height);
    for (name, img, c) in [
        ("rendered rgb", inp.rgb, 3),
        ("rendered alpha", inp.alpha, 1),
        ("rendered depth", inp.depth, 1),
        ("rendered normal", inp.normal, 3),
    ] {
        check_shape(name, img, w, h, c)?;
    }
    let view = TrainView {
        name: String::new(),
        camera: urbangs_engine::camera::Camera {
            intrinsics: *inp.intrinsics,
            pose: urbangs_engine::camera::Pose::identity(),
        },
        image: inp.target.clone(),
        mask: inp.mask.map(<[bool]>::to_vec),
        prior_normal: inp.priors.normal.cloned(),
        prior_inv_depth: inp.priors.inv_depth.cloned(),
    };
    let setup = LossSetup::for_view(cfg, &view, inp.geometry)?;
    let n = w * h;
    let mut images = vec![0.0f32; IMAGE_FLOATS * n];
    for p in 0..n {
        let o = &mut images[IMAGE_FLOATS * p..IMAGE_FLOATS * (p + 1)];
        o[0..3].copy_from_slice(&inp.rgb.data[3 * p..3 * p + 3]);
        o[3] = inp.alpha.data[p];
        o[4] = inp.depth.data[p];
        o[5..8].copy_from_slice(&inp.normal.data[3 * p..3 * p + 3]);
    }
    let k = LossKernels::new(dev);
    let loss = DeviceLoss::new(dev, &k, n);
    let link = Link::new(dev.clone());
    link.write(&loss.images, 0, bytemuck::cast_slice(&images));
    link.write(&loss.view, 0, bytemuck::cast_slice(&pack_view(&view)));
    let mut enc = link.encoder();
    loss.record(&link, &k, &mut enc, &setup);
    let back = link
        .read(
            enc,
            &[
                (&loss.gin, 0, (4 * GRAD_FLOATS * n) as u64),
                (loss.sums(), 0, SUMS_BYTES),
            ],
        )
        .map_err(EvaluateError::Device)?;
    let gin: Vec<f32> = bytemuck::pod_collect_to_vec(&back[0]);
    let sums: Vec<f32> = bytemuck::pod_collect_to_vec(&back[1]);
    let pick = |from: usize, count: usize| -> Vec<f32> {
        (0..n)
            .flat_map(|p| gin[GRAD_FLOATS * p + from..GRAD_FLOATS * p + from + count].to_vec())
            .collect()
    };
    let a = setup.active;
    Ok(LossOutput {
        terms: setup.terms(&sums, None),
        active: ActiveTerms {
            flatten: false,
            ..a
        },
        grad_rgb: ImageF32::from_vec(w, h, 3, pick(0, 3)),
        grad_depth: (a.dnormal.is_some() || a.inv_depth)
            .then(|| ImageF32::from_vec(w, h, 1, pick(4, 1))),
        grad_normal: a.normal.then(|| ImageF32::from_vec(w, h, 3, pick(5, 3))),
        grad_log_scales: None,
        confidence: None,
    })
}
