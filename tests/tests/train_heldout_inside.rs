//! A held-out camera inside the training cameras' hull, closer to the
//! object than any of them: the view in which floaters (opaque Gaussians in
//! free space that no training view penalises) would show.
//!
//! The scene is an object in a void, so every stray Gaussian is visible: a
//! textured box of Gaussians, photographed prior-free by ten cameras on a
//! 120° arc at 4 m (the set-up of an object capture such as lund_door) and
//! held out from 2.3 m on the bisector of the two central cameras, at
//! their elevation. Every camera's focal length is proportional to its
//! distance, so the object covers the same pixels in every view and the
//! held-out view asks for no detail the training views lack.
//!
//! Checked: (almost) no held-out pixel is rendered in front of the
//! object's surface (a floater) or covers the void beside it beyond the silhouette's rim,
//! and the held-out PSNR stays above a floor. The measured gap to
//! the training views (docs/benchmarks.md, "Held-out camera inside the
//! hull") comes from the silhouettes, not from free-space Gaussians.

use glam::DVec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use urbangs_engine::camera::{Camera, Intrinsics};
use urbangs_engine::densify::OpacityPruner;
use urbangs_engine::gaussians::{Gaussians, SH_C0, logit, sh_coeffs};
use urbangs_engine::mesh::preview::look_at;
use urbangs_engine::raster::{CpuRasterizer, Rasterizer, RenderOptions};
use urbangs_engine::train::eval::mean_psnr_ssim;
use urbangs_engine::train::init;
use urbangs_engine::train::trainer::{TrainConfig, TrainView, Trainer};

const ITERATIONS: u64 = 1000;
const WIDTH: usize = 96;
const HEIGHT: usize = 72;
/// Focal length of a camera 4 m from the target.
const FOCAL_AT_4M: f64 = 82.5;
/// The point every camera looks at: the centre of the box.
const TARGET: DVec3 = DVec3::new(0.0, 0.0, 0.6);
/// Training cameras: radius and height of the arc.
const ARC_RADIUS: f64 = 4.0;
const ARC_HEIGHT: f64 = 1.5;
const HELD_OUT_RADIUS: f64 = 2.3;
/// A rendered depth this far in front of the surface is a floater (8 % of
/// the held-out camera's distance to the box).
const FLOATER_MARGIN: f32 = 0.15;

/// Smooth colours, so that resolution is not what is tested.
fn colour(p: DVec3) -> [f32; 3] {
    let (x, y, z) = (p.x as f32, p.y as f32, p.z as f32);
    [
        0.5 + 0.35 * (3.0 * x + 1.3 * z).sin(),
        0.5 + 0.35 * (2.5 * y - 1.7 * z + 0.4).sin(),
        0.5 + 0.3 * (2.0 * x + 2.0 * y + 1.0).cos(),
    ]
}

/// The ground-truth object: the five visible faces of a 1.2 m box standing
/// on `z = 0`, one opaque round Gaussian every 4 cm.
fn object() -> Gaussians {
    let mut g = Gaussians::empty(0);
    let k = sh_coeffs(0);
    let mut add = |p: DVec3| {
        let c = colour(p);
        let mut sh = vec![0.0f32; 3 * k];
        for (s, c) in sh.iter_mut().zip(c) {
            *s = (c - 0.5) / SH_C0;
        }
        g.push(
            p.as_vec3().to_array(),
            [0.03f32.ln(); 3],
            [1.0, 0.0, 0.0, 0.0],
            logit(0.95),
            &sh,
        );
    };
    let step = 0.04;
    let n = (1.2 / step) as i32;
    for i in 0..=n {
        for j in 0..=n {
            let (u, v) = (-0.6 + i as f64 * step, -0.6 + j as f64 * step);
            let w = j as f64 * step;
            add(DVec3::new(u, v, 1.2));
            add(DVec3::new(u, -0.6, w));
            add(DVec3::new(u, 0.6, w));
            add(DVec3::new(-0.6, u, w));
            add(DVec3::new(0.6, u, w));
        }
    }
    g
}

/// A camera at `radius` from the box's axis, `azimuth_deg` around it, on
/// the cone of the training arc's elevation, looking at [`TARGET`].
fn camera_at(radius: f64, azimuth_deg: f64) -> Camera {
    let a = azimuth_deg.to_radians();
    let height = TARGET.z + (ARC_HEIGHT - TARGET.z) * radius / ARC_RADIUS;
    let eye = DVec3::new(radius * a.cos(), radius * a.sin(), height);
    let f = FOCAL_AT_4M * (TARGET - eye).length() / ARC_RADIUS;
    let k = Intrinsics {
        width: WIDTH as u32,
        height: HEIGHT as u32,
        fx: f,
        fy: f,
        cx: WIDTH as f64 / 2.0,
        cy: HEIGHT as f64 / 2.0,
    };
    look_at(eye, TARGET, DVec3::Z, k)
}

fn photograph(gt: &Gaussians, name: &str, camera: Camera, background: [f32; 3]) -> TrainView {
    let opts = RenderOptions {
        background,
        ..RenderOptions::default()
    };
    let (out, _) = CpuRasterizer.forward(gt, &camera, &opts).unwrap();
    let mut image = out.rgb;
    for v in &mut image.data {
        *v = v.clamp(0.0, 1.0);
    }
    TrainView {
        name: name.into(),
        camera,
        image,
        mask: None,
        prior_normal: None,
        prior_inv_depth: None,
    }
}

/// SfM-like initialisation: 800 surface points, jittered by up to 2 cm,
/// with their true colours.
fn sparse_points(gt: &Gaussians) -> Gaussians {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let (mut points, mut colours) = (Vec::new(), Vec::new());
    for _ in 0..800 {
        let m = gt.mean(rng.random_range(0..gt.len()));
        points.push(m.map(|c| c + rng.random_range(-0.02..0.02)));
        colours.push(colour(DVec3::from_array(m.map(f64::from))));
    }
    init::from_points(&points, &colours, 3)
}

#[test]
fn held_out_camera_inside_the_hull_sees_no_floaters() {
    let gt = object();
    let config = TrainConfig {
        iterations: ITERATIONS,
        ..TrainConfig::default()
    };
    let background = config.background;
    let train: Vec<TrainView> = (0..10)
        .map(|i| {
            let azimuth = -60.0 + 120.0 * i as f64 / 9.0;
            photograph(
                &gt,
                &format!("arc{i}"),
                camera_at(ARC_RADIUS, azimuth),
                background,
            )
        })
        .collect();
    let held_out = photograph(&gt, "held-out", camera_at(HELD_OUT_RADIUS, 0.0), background);

    let cameras: Vec<_> = train.iter().map(|v| v.camera).collect();
    let extent = init::scene_extent(&cameras);
    let mut trainer = Trainer::new(config, sparse_points(&gt), None, extent);
    let mut pruner = OpacityPruner { ratio: 0.0 };
    while !trainer.done() {
        trainer.step(&train, &mut pruner).unwrap();
    }
    let state = trainer.state().unwrap();
    let model = &state.model;

    let psnr = |v: &TrainView| {
        mean_psnr_ssim(&CpuRasterizer, model, std::slice::from_ref(v), background)
            .unwrap()
            .0
    };
    let train_psnr: Vec<f64> = train.iter().map(psnr).collect();
    let train_mean = train_psnr.iter().sum::<f64>() / train_psnr.len() as f64;
    let held_psnr = psnr(&held_out);

    let opts = RenderOptions {
        background,
        ..RenderOptions::default()
    };
    let (truth, _) = CpuRasterizer.forward(&gt, &held_out.camera, &opts).unwrap();
    let (render, _) = CpuRasterizer
        .forward(model, &held_out.camera, &opts)
        .unwrap();
    let (mut in_front, mut in_void) = (0, 0);
    for p in 0..WIDTH * HEIGHT {
        if render.alpha.data[p] < 0.5 {
            continue;
        }
        if truth.alpha.data[p] < 0.1 {
            in_void += 1;
        } else if render.depth.data[p] < truth.depth.data[p] - FLOATER_MARGIN {
            in_front += 1;
        }
    }
    let object_pixels = truth.alpha.data.iter().filter(|&&a| a >= 0.1).count();
    eprintln!(
        "{ITERATIONS} iterations, {} Gaussians: train PSNR {train_mean:.2} dB \
         (views {train_psnr:.2?}), held-out {held_psnr:.2} dB; held-out pixels in front of \
         the surface {in_front}, covering the void {in_void} (object: {object_pixels} pixels)",
        model.len()
    );
    // Measured: none beyond 15 cm (one pixel beyond 10 cm, at an edge). The
    // allowance absorbs edge pixels of another SIMD width's run; a floater
    // covers tens of pixels.
    assert!(
        in_front * 100 <= object_pixels,
        "{in_front} held-out pixels lie in front of the surface: floaters"
    );
    // Measured: 130 pixels against 1466, about a one-pixel ring around the
    // silhouette; a veil would cover part of the 5446 void pixels.
    assert!(
        in_void * 5 <= object_pixels,
        "{in_void} held-out pixels cover the void beside a {object_pixels}-pixel object"
    );
    assert!(
        held_psnr >= 22.0,
        "held-out PSNR {held_psnr:.2} dB (train views {train_mean:.2} dB)"
    );
}
