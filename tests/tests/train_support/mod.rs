//! Shared set-up of the trainer tests: the `tiny` synthetic city turned into
//! training views in memory, straight from the engine (no stage binaries),
//! with SfM initialisation and monocular priors aligned to the SfM depths
//! the way the prior-alignment stage does it (per-view robust scale/shift
//! of the inverse-relative prior against `1/z` of the SfM points seen).

#![allow(dead_code)]

use urbangs_engine::densify::BackgroundSphere;
use urbangs_engine::gaussians::Gaussians;
use urbangs_engine::image::ImageF32;
use urbangs_engine::priors::align::{AlignParams, fit_view};
use urbangs_engine::priors::maps::sample_depth;
use urbangs_engine::raster::{CpuRasterizer, Rasterizer, RenderOptions};
use urbangs_engine::synth::{Preset, Split, Synth, SynthConfig};
use urbangs_engine::train::eval::mean_psnr_ssim;
use urbangs_engine::train::init;
use urbangs_engine::train::sky::{SkyLayout, SkySphere, sky_gaussians};
use urbangs_engine::train::trainer::{TrainView, Trainer};

/// Below this relative inverse depth a prior pixel is taken as sky (the
/// simulated estimator maps the sky to the bottom of its `[0, 1]` range).
const SKY_PRIOR: f32 = 0.02;

pub struct SynthData {
    pub train: Vec<TrainView>,
    pub test: Vec<TrainView>,
    /// Exact z-depth (0 = sky) of the test views, for geometry checks.
    pub test_depth: Vec<Vec<f32>>,
    pub init: Gaussians,
    pub extent: f64,
}

pub fn tiny(with_priors: bool) -> SynthData {
    let synth = Synth::new(SynthConfig::preset(Preset::Tiny), 0);
    let sfm = synth.sfm();
    let train_views = synth.split(Split::Train);
    let renders: Vec<_> = train_views.iter().map(|v| synth.render(v)).collect();

    // One Gaussian per SfM point, coloured from the first image it was seen in.
    let mut pts = Vec::new();
    let mut cols = Vec::new();
    for p in &sfm.points {
        let Some(&(ordinal, kp)) = p.track.first() else {
            continue;
        };
        let xy = sfm.keypoints[ordinal][kp as usize].xy;
        let img = &renders[ordinal].rgb;
        let (x, y) = (
            (xy[0] as usize).min(img.width - 1),
            (xy[1] as usize).min(img.height - 1),
        );
        let c = img.pixel(x, y);
        pts.push(p.xyz.as_vec3().to_array());
        cols.push([c[0], c[1], c[2]]);
    }
    let init = init::from_points(&pts, &cols, 3);
    let cams: Vec<_> = train_views.iter().map(|v| v.camera).collect();
    let extent = init::scene_extent(&cams);

    let mut train = Vec::new();
    for (ordinal, (view, render)) in train_views.iter().zip(&renders).enumerate() {
        let (w, h) = (render.rgb.width, render.rgb.height);
        let (mut prior_normal, mut prior_inv_depth) = (None, None);
        if with_priors {
            let (rel_inv, normals) = synth.priors(view, render);
            let rel = ImageF32::from_vec(w, h, 1, rel_inv);
            // SfM correspondences of this view: prior value vs 1/z.
            let (mut x, mut y) = (Vec::new(), Vec::new());
            for kp in &sfm.keypoints[ordinal] {
                let Some(pi) = kp.point else { continue };
                let pc = view.camera.pose.world_to_camera(sfm.points[pi].xyz);
                let p = sample_depth(&rel, kp.xy[0], kp.xy[1]);
                if pc.z > 0.0 && p.is_finite() && p > SKY_PRIOR {
                    x.push(p as f64);
                    y.push(1.0 / pc.z);
                }
            }
            if let Ok(fit) = fit_view(&x, &y, &AlignParams::default()) {
                let inv: Vec<f32> = rel
                    .data
                    .iter()
                    .map(|&p| {
                        let v = fit.scale * p as f64 + fit.shift;
                        if p > SKY_PRIOR && v > 0.0 {
                            v as f32
                        } else {
                            0.0
                        }
                    })
                    .collect();
                prior_inv_depth = Some(ImageF32::from_vec(w, h, 1, inv));
            }
            prior_normal = Some(ImageF32::from_vec(w, h, 3, normals));
        }
        train.push(TrainView {
            name: view.stem.clone(),
            camera: view.camera,
            image: render.rgb.clone(),
            mask: None,
            prior_normal,
            prior_inv_depth,
        });
    }
    let mut test = Vec::new();
    let mut test_depth = Vec::new();
    for view in synth.split(Split::Val) {
        let r = synth.render(view);
        test.push(TrainView {
            name: view.stem.clone(),
            camera: view.camera,
            image: r.rgb,
            mask: None,
            prior_normal: None,
            prior_inv_depth: None,
        });
        test_depth.push(r.depth);
    }
    SynthData {
        train,
        test,
        test_depth,
        init,
        extent,
    }
}

/// Adds the sky Gaussians the train stage adds in coarse mode (`sky=on`,
/// `layout`, sphere at 10× the scene radius) to `d.init`; returns the region
/// density control must leave alone (`DensifyConfig::background`).
pub fn add_sky(d: &mut SynthData, layout: &SkyLayout) -> BackgroundSphere {
    let cams: Vec<_> = d.train.iter().map(|v| v.camera).collect();
    let points: Vec<[f32; 3]> = (0..d.init.len()).map(|i| d.init.mean(i)).collect();
    let sphere = SkySphere::around(&cams, &points, 10.0);
    let sky = sky_gaussians(&sphere, &d.train, layout, d.init.sh_degree);
    d.init.extend(&sky);
    sphere.background()
}

/// Mean PSNR of the trainer's model over `views` (the render clamped to
/// `[0, 1]`, as an image would be).
pub fn mean_psnr(trainer: &Trainer, views: &[TrainView]) -> f64 {
    let state = trainer.state().unwrap();
    mean_psnr_ssim(
        &CpuRasterizer,
        &state.model,
        views,
        trainer.config.background,
    )
    .unwrap()
    .0
}

/// Median absolute error of the rendered depth against the exact depth over
/// pixels that see geometry (GT depth > 0) and are covered by the model.
pub fn median_depth_error(trainer: &Trainer, views: &[TrainView], gt: &[Vec<f32>]) -> f64 {
    let opts = RenderOptions {
        background: trainer.config.background,
        ..RenderOptions::default()
    };
    let state = trainer.state().unwrap();
    let mut errs = Vec::new();
    for (v, g) in views.iter().zip(gt) {
        let (out, _) = CpuRasterizer
            .forward(&state.model, &v.camera, &opts)
            .unwrap();
        for (p, &z) in g.iter().enumerate() {
            if z > 0.0 && out.alpha.data[p] > 0.5 {
                errs.push((out.depth.data[p] - z).abs() as f64);
            }
        }
    }
    errs.sort_by(f64::total_cmp);
    errs[errs.len() / 2]
}
