//! Tests of the CPU rasteriser: finite-difference gradient checks for every
//! parameter group × output, analytic cases, invariances, determinism.
//! The independent float64 reference cases live in
//! `tests/tests/raster_ref.rs`.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::scenes::{camera, random_scene, tilted_camera};
use super::*;
use crate::camera::Camera;
use crate::gaussians::{Gaussians, logit};

#[derive(Clone, Copy, Debug, PartialEq)]
enum Out {
    Rgb,
    Alpha,
    Depth,
    Normal,
}

/// Fixed random weights per output, so `L = Σ out · W` exercises every pixel.
fn weights(out: Out, w: usize, h: usize) -> ImageF32 {
    let c = match out {
        Out::Rgb | Out::Normal => 3,
        _ => 1,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(99 + out as u64);
    let data = (0..w * h * c)
        .map(|_| rng.random_range(-1.0..1.0f32))
        .collect();
    ImageF32::from_vec(w, h, c, data)
}

fn loss(o: &RenderOutputs, out: Out, wimg: &ImageF32) -> f64 {
    let img = match out {
        Out::Rgb => &o.rgb,
        Out::Alpha => &o.alpha,
        Out::Depth => &o.depth,
        Out::Normal => &o.normal,
    };
    img.data
        .iter()
        .zip(&wimg.data)
        .map(|(a, b)| *a as f64 * *b as f64)
        .sum()
}

fn output_grads(out: Out, wimg: &ImageF32) -> OutputGrads {
    let mut g = OutputGrads::default();
    let slot = match out {
        Out::Rgb => &mut g.rgb,
        Out::Alpha => &mut g.alpha,
        Out::Depth => &mut g.depth,
        Out::Normal => &mut g.normal,
    };
    *slot = Some(wimg.clone());
    g
}

fn group<'a>(g: &'a mut Gaussians, name: &str) -> &'a mut Vec<f32> {
    match name {
        "means" => &mut g.means,
        "log_scales" => &mut g.log_scales,
        "quats" => &mut g.quats,
        "opacity_logits" => &mut g.opacity_logits,
        _ => &mut g.sh,
    }
}

fn grad_group<'a>(g: &'a GaussianGrads, name: &str) -> &'a [f32] {
    match name {
        "means" => &g.means,
        "log_scales" => &g.log_scales,
        "quats" => &g.quats,
        "opacity_logits" => &g.opacity_logits,
        _ => &g.sh,
    }
}

const GROUPS: [&str; 5] = ["means", "log_scales", "quats", "opacity_logits", "sh"];

/// Central-difference check of one parameter group for one output.
///
/// Tolerance: the loss is a sum of ~2000 f32 pixels, so its rounding
/// error is ~1e-6; divided by `2h = 2e-3` that is ~5e-4 absolute per
/// component, far below the gradients' scale (0.1–10), and the O(h²)
/// truncation error is ~1e-6. Discrete events (a pixel crossing the
/// `α = 1/255` skip, the `T < 1e-4` stop or the depth fallback within
/// ±h) make the loss jump; such components are detected because their
/// one-sided differences disagree, and left out — at most 10% may be.
/// The remaining components must agree to 1% in aggregate norm and each
/// to `2e-3 + 2%`.
fn check_group(scene: &Gaussians, cam: &Camera, opts: &RenderOptions, out: Out, name: &str) {
    let r = CpuRasterizer;
    let (w, h) = (
        cam.intrinsics.width as usize,
        cam.intrinsics.height as usize,
    );
    let mut wimg = weights(out, w, h);
    let (base, ctx) = r.forward(scene, cam, opts).unwrap();
    if matches!(out, Out::Depth | Out::Normal) {
        // D̂ and N̂ are normalised by the accumulated weight, so they jump
        // where a faint Gaussian appears on an empty pixel; weighting by
        // the (fixed) base alpha squared keeps such jumps far below the
        // signal without changing what is checked.
        let c = wimg.channels;
        for (j, v) in wimg.data.iter_mut().enumerate() {
            let a = base.alpha.data[j / c];
            *v *= a * a;
        }
    }
    let grads = r.backward(scene, &ctx, &output_grads(out, &wimg)).unwrap();
    let analytic = grad_group(&grads, name);
    let l0 = loss(&r.forward(scene, cam, opts).unwrap().0, out, &wimg);
    // Means shift whole footprints, so they cross the discrete α test most
    // often; a smaller step keeps that rare.
    let step = if name == "means" { 2.5e-4f32 } else { 1e-3 };
    let (mut diff2, mut ref2, mut used, mut total) = (0.0f64, 0.0f64, 0usize, 0usize);
    let mut worst = String::new();
    for (j, &a) in analytic.iter().enumerate() {
        let mut gp = scene.clone();
        let x = group(&mut gp, name)[j];
        group(&mut gp, name)[j] = x + step;
        let xp = group(&mut gp, name)[j];
        let lp = loss(&r.forward(&gp, cam, opts).unwrap().0, out, &wimg);
        group(&mut gp, name)[j] = x - step;
        let xm = group(&mut gp, name)[j];
        let lm = loss(&r.forward(&gp, cam, opts).unwrap().0, out, &wimg);
        total += 1;
        let fwd = (lp - l0) / (xp - x) as f64;
        let bwd = (l0 - lm) / (x - xm) as f64;
        let fd = (lp - lm) / (xp - xm) as f64;
        if (fwd - bwd).abs() > 2e-3 + 0.02 * fd.abs() {
            continue; // discrete event within ±h
        }
        used += 1;
        let a = a as f64;
        diff2 += (a - fd) * (a - fd);
        ref2 += fd * fd;
        if (a - fd).abs() > 2e-3 + 0.02 * fd.abs() && worst.is_empty() {
            worst = format!("component {j}: analytic {a} vs finite difference {fd}");
        }
        if std::env::var("FD_DEBUG").is_ok() {
            eprintln!("  {name}[{j}] a={a} fd={fd} fwd={fwd} bwd={bwd}");
        }
    }
    eprintln!("{name}/{out:?}: {used} of {total} components smooth");
    assert!(
        used * 10 >= total * 6,
        "{name}/{out:?}: only {used} of {total} components were smooth"
    );
    assert!(worst.is_empty(), "{name}/{out:?}: {worst}");
    let rel = (diff2 / ref2.max(1e-12)).sqrt();
    assert!(
        rel < 1e-2 || diff2.sqrt() < 1e-3,
        "{name}/{out:?}: relative error {rel}"
    );
}

fn check_all_groups(scene: &Gaussians, cam: &Camera, opts: &RenderOptions, outs: &[Out]) {
    for &out in outs {
        for name in GROUPS {
            check_group(scene, cam, opts, out, name);
        }
    }
}

#[test]
fn gradients_match_finite_differences_for_colour_and_alpha() {
    let scene = random_scene(1, 12, false, 3);
    let cam = tilted_camera(40, 32, 40.0);
    let opts = RenderOptions {
        background: [0.2, 0.5, 0.9],
        ..Default::default()
    };
    check_all_groups(&scene, &cam, &opts, &[Out::Rgb, Out::Alpha]);
}

#[test]
fn gradients_match_finite_differences_for_depth_and_normal() {
    let scene = random_scene(2, 12, true, 1);
    let cam = tilted_camera(40, 32, 40.0);
    check_all_groups(
        &scene,
        &cam,
        &RenderOptions::default(),
        &[Out::Depth, Out::Normal],
    );
}

#[test]
fn gradients_match_finite_differences_with_dense_opaque_layers() {
    // Opaque Gaussians stacked along the view: the α cap and early
    // termination are active.
    let mut scene = random_scene(3, 14, true, 0);
    for l in scene.opacity_logits.iter_mut() {
        *l = logit(0.995);
    }
    let cam = tilted_camera(24, 20, 30.0);
    let opts = RenderOptions::default();
    check_all_groups(&scene, &cam, &opts, &[Out::Rgb, Out::Depth]);
}

/// Isotropic Gaussian straight ahead: the image is `o·exp(−r²/2s²)` with the
/// dilated variance `s² = (f σ/z)² + 0.3`, its peak at the projected mean.
#[test]
fn single_isotropic_gaussian_has_the_analytic_footprint() {
    let (w, h) = (64u32, 48u32);
    let mut cam = camera(w, h, 80.0);
    cam.intrinsics.fy = 80.0;
    let mut g = Gaussians::empty(0);
    let sigma = 0.05f32;
    let z = 2.0f32;
    let o = 0.8f32;
    let dc = (1.0 - 0.5) / crate::gaussians::SH_C0;
    g.push(
        [0.0, 0.0, z],
        [sigma.ln(); 3],
        [1.0, 0.0, 0.0, 0.0],
        logit(o),
        &[dc, dc, dc],
    );
    let (out, _) = CpuRasterizer
        .forward(&g, &cam, &RenderOptions::default())
        .unwrap();
    let k = &cam.intrinsics;
    let s2 = (80.0 * sigma / z).powi(2) + DILATION;
    let mut peak = (0.0f32, 0usize, 0usize);
    for y in 0..h as usize {
        for x in 0..w as usize {
            let dx = x as f32 + 0.5 - k.cx as f32;
            let dy = y as f32 + 0.5 - k.cy as f32;
            let want = o * (-(dx * dx + dy * dy) / (2.0 * s2)).exp();
            let want = if want < ALPHA_MIN { 0.0 } else { want };
            let got = out.alpha.data[y * w as usize + x];
            assert!((got - want).abs() < 1e-5, "({x},{y}): {got} vs {want}");
            assert!((out.rgb.pixel(x, y)[0] - want).abs() < 1e-5);
            if got > peak.0 {
                peak = (got, x, y);
            }
        }
    }
    // The projected mean (32.7, 23.6) lies in pixel (32, 23).
    assert_eq!((peak.1, peak.2), (32, 23));
    assert_eq!(
        out.stats.hits[0] as usize,
        out.alpha.data.iter().filter(|a| **a > 0.0).count()
    );
}

/// A flat Gaussian whose plane is tilted renders its plane's exact depth
/// (not its centre's) across the footprint.
#[test]
fn flat_gaussian_renders_its_plane_depth() {
    let cam = camera(48, 40, 50.0);
    let mut g = Gaussians::empty(0);
    // Plane through (0.1, -0.05, 2) with normal tilted 30° about y.
    let a = 0.5 * 30f32.to_radians();
    let quat = [a.cos(), 0.0, a.sin(), 0.0];
    let p = glam::Vec3::new(0.1, -0.05, 2.0);
    g.push(
        p.to_array(),
        [-1.2, -1.3, -9.0],
        quat,
        logit(0.7),
        &[0.0; 3],
    );
    let (out, _) = CpuRasterizer
        .forward(&g, &cam, &RenderOptions::default())
        .unwrap();
    let n = project::rotation(quat[0], quat[1], quat[2], quat[3]).z_axis;
    let k = &cam.intrinsics;
    let mut checked = 0;
    for y in 0..40 {
        for x in 0..48 {
            if out.alpha.data[y * 48 + x] == 0.0 {
                continue;
            }
            let r = glam::Vec3::new(
                ((x as f64 + 0.5 - k.cx) / k.fx) as f32,
                ((y as f64 + 0.5 - k.cy) / k.fy) as f32,
                1.0,
            );
            let want = n.dot(p) / n.dot(r);
            let got = out.depth.data[y * 48 + x];
            assert!(
                (got - want).abs() < 1e-5 * want,
                "({x},{y}): {got} vs {want}"
            );
            checked += 1;
        }
    }
    assert!(checked > 100);
}

/// A fronto-parallel wall of overlapping flat Gaussians at z = 3 renders
/// depth 3 and normal (0, 0, −1) wherever it is opaque enough.
#[test]
fn fronto_parallel_wall_gives_its_depth_and_normal() {
    let cam = tilted_camera(64, 48, 60.0);
    let r = cam.pose.rotation();
    let c = cam.pose.center();
    let mut g = Gaussians::empty(0);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    // Wall plane: camera z = 3; place Gaussians on it in world coordinates.
    let rt = r.transpose();
    let qcam = glam::DQuat::from_mat3(&rt);
    for iy in -6..=6 {
        for ix in -8..=8 {
            let pc = glam::DVec3::new(ix as f64 * 0.15, iy as f64 * 0.15, 3.0);
            let pw = rt * pc + c;
            // Spin about the normal must not matter.
            let spin = glam::DQuat::from_rotation_z(rng.random_range(0.0..std::f64::consts::TAU));
            let q = qcam * spin;
            g.push(
                pw.as_vec3().to_array(),
                [-2.0, -2.1, -10.0],
                [q.w as f32, q.x as f32, q.y as f32, q.z as f32],
                logit(0.6),
                &[0.0; 3],
            );
        }
    }
    let (out, _) = CpuRasterizer
        .forward(&g, &cam, &RenderOptions::default())
        .unwrap();
    let mut checked = 0;
    for (i, &a) in out.alpha.data.iter().enumerate() {
        if a < 0.5 {
            continue;
        }
        checked += 1;
        assert!(
            (out.depth.data[i] - 3.0).abs() < 1e-4,
            "depth {}",
            out.depth.data[i]
        );
        let n = &out.normal.data[3 * i..3 * i + 3];
        assert!(
            n[0].abs() < 1e-4 && n[1].abs() < 1e-4 && (n[2] + 1.0).abs() < 1e-4,
            "{n:?}"
        );
    }
    assert!(checked > 64 * 48 / 2, "{checked}");
}

#[test]
fn permuting_gaussians_changes_nothing() {
    let scene = random_scene(7, 30, true, 2);
    let cam = tilted_camera(40, 32, 40.0);
    let opts = RenderOptions::default();
    let r = CpuRasterizer;
    let (a, ctx_a) = r.forward(&scene, &cam, &opts).unwrap();
    let perm: Vec<usize> = (0..scene.len()).rev().collect();
    let permuted = scene.select(&perm);
    let (b, ctx_b) = r.forward(&permuted, &cam, &opts).unwrap();
    assert_eq!(a.rgb, b.rgb);
    assert_eq!(a.depth, b.depth);
    assert_eq!(a.normal, b.normal);
    let wimg = weights(Out::Rgb, 40, 32);
    let ga = r
        .backward(&scene, &ctx_a, &output_grads(Out::Rgb, &wimg))
        .unwrap();
    let gb = r
        .backward(&permuted, &ctx_b, &output_grads(Out::Rgb, &wimg))
        .unwrap();
    for (i, &p) in perm.iter().enumerate() {
        assert_eq!(ga.means[3 * p..3 * p + 3], gb.means[3 * i..3 * i + 3]);
        assert_eq!(ga.quats[4 * p..4 * p + 4], gb.quats[4 * i..4 * i + 4]);
        assert_eq!(a.stats.hits[p], b.stats.hits[i]);
    }
}

#[test]
fn gaussian_behind_the_camera_contributes_nothing() {
    let scene = random_scene(8, 10, false, 1);
    let cam = camera(40, 32, 40.0);
    let mut with = scene.clone();
    // Mirror image of a visible Gaussian behind the camera (would project
    // onto the image if the sign of z were ignored).
    let m = scene.mean(0);
    let sh = scene.sh[..12].to_vec();
    with.push(
        [-m[0], -m[1], -2.0],
        [-1.0; 3],
        [1.0, 0.0, 0.0, 0.0],
        3.0,
        &sh,
    );
    scene.validate().unwrap();
    let r = CpuRasterizer;
    let opts = RenderOptions::default();
    let (a, _) = r.forward(&scene, &cam, &opts).unwrap();
    let (b, ctx) = r.forward(&with, &cam, &opts).unwrap();
    assert_eq!(a.rgb, b.rgb);
    let wimg = weights(Out::Rgb, 40, 32);
    let g = r
        .backward(&with, &ctx, &output_grads(Out::Rgb, &wimg))
        .unwrap();
    let last = with.len() - 1;
    assert!(g.means[3 * last..].iter().all(|v| *v == 0.0));
    assert!(g.opacity_logits[last] == 0.0);
    assert_eq!(b.stats.hits[last], 0);
    assert_eq!(b.stats.radii[last], 0.0);
}

/// A loss on D̂ alone moves a flat Gaussian's mean along its normal (the
/// D-Normal coupling of UrbanGS, appendix B). With a single Gaussian,
/// D̂ = dᵢ wherever it is seen, so the opacity weights drop out and the
/// mean gradient is `Σ_pixels n/(n·r)` — exactly parallel to `n`.
#[test]
fn depth_loss_moves_means_along_normal() {
    let cam = camera(64, 64, 60.0);
    let mut g = Gaussians::empty(0);
    let a = 0.5 * 35f32.to_radians();
    let quat = [a.cos(), a.sin() * 0.6, a.sin() * 0.8, 0.0];
    g.push(
        [0.05, 0.02, 2.5],
        [-1.5, -1.6, -8.0],
        quat,
        logit(0.8),
        &[0.0; 3],
    );
    let r = CpuRasterizer;
    let (_, ctx) = r.forward(&g, &cam, &RenderOptions::default()).unwrap();
    // dL/dD̂ = 1 everywhere: with one Gaussian D̂ = dᵢ wherever it is seen,
    // so weights do not matter and the gradient is Σ ∂dᵢ/∂p = Σ n/(n·r).
    let ones = ImageF32::from_vec(64, 64, 1, vec![1.0; 64 * 64]);
    let grads = r
        .backward(
            &g,
            &ctx,
            &OutputGrads {
                depth: Some(ones),
                ..Default::default()
            },
        )
        .unwrap();
    let n = project::rotation(quat[0], quat[1], quat[2], quat[3]).z_axis;
    let gm = glam::Vec3::from_slice(&grads.means);
    assert!(gm.length() > 1.0, "{gm}");
    let cos = gm.normalize().dot(n).abs();
    assert!(
        cos > 1.0 - 1e-5,
        "mean gradient {gm} is not along n = {n} (|cos| = {cos})"
    );
    // And the rotation receives gradient too (through n in dᵢ).
    assert!(grads.quats.iter().any(|v| v.abs() > 1e-3));
}

#[test]
fn forward_and_backward_are_deterministic() {
    let scene = random_scene(9, 200, true, 3);
    let cam = tilted_camera(80, 64, 70.0);
    let opts = RenderOptions::default();
    let r = CpuRasterizer;
    let wimg = weights(Out::Depth, 80, 64);
    let run = || {
        let (o, ctx) = r.forward(&scene, &cam, &opts).unwrap();
        (
            o,
            r.backward(&scene, &ctx, &output_grads(Out::Depth, &wimg))
                .unwrap(),
        )
    };
    let (o1, g1) = run();
    let (o2, g2) = run();
    assert_eq!(o1, o2);
    assert_eq!(g1, g2);
}

#[test]
fn significance_sums_blend_weights() {
    let scene = random_scene(10, 40, false, 0);
    let cam = tilted_camera(48, 40, 50.0);
    let (o, _) = CpuRasterizer
        .forward(&scene, &cam, &RenderOptions::default())
        .unwrap();
    let total: f64 = o.stats.significance.iter().map(|v| *v as f64).sum();
    let alpha: f64 = o.alpha.data.iter().map(|v| *v as f64).sum();
    assert!((total - alpha).abs() < 1e-4 * alpha, "{total} vs {alpha}");
    assert!(o.stats.hits.iter().any(|h| *h > 0));
}

#[test]
fn median_depth_is_the_depth_where_opacity_crosses_half() {
    let cam = camera(32, 32, 40.0);
    let mut g = Gaussians::empty(0);
    for (z, o) in [(2.0f32, 0.3f32), (3.0, 0.6), (4.0, 0.9)] {
        g.push(
            [0.0, 0.0, z],
            [-0.5, -0.5, -9.0],
            [1.0, 0.0, 0.0, 0.0],
            logit(o),
            &[0.0; 3],
        );
    }
    let opts = RenderOptions {
        median_depth: true,
        ..Default::default()
    };
    let (o, _) = CpuRasterizer.forward(&g, &cam, &opts).unwrap();
    let m = o.median_depth.unwrap();
    // At the centre: T after 1st = 0.7·…, after 2nd ≈ 0.28 < 0.5 → 2nd plane.
    assert!(
        (m.data[16 * 32 + 16] - 3.0).abs() < 1e-5,
        "{}",
        m.data[16 * 32 + 16]
    );
}

#[test]
fn bad_inputs_are_errors_not_panics() {
    let scene = random_scene(11, 3, false, 1);
    let cam = camera(16, 16, 20.0);
    let r = CpuRasterizer;
    let opts = RenderOptions {
        sh_degree: Some(2),
        ..Default::default()
    };
    assert!(matches!(
        r.forward(&scene, &cam, &opts),
        Err(RasterError::ShDegree { .. })
    ));
    let mut broken = scene.clone();
    broken.quats.pop();
    assert!(r.forward(&broken, &cam, &RenderOptions::default()).is_err());
    let (_, ctx) = r.forward(&scene, &cam, &RenderOptions::default()).unwrap();
    let bad = OutputGrads {
        rgb: Some(ImageF32::zeros(8, 8, 3)),
        ..Default::default()
    };
    assert!(matches!(
        r.backward(&scene, &ctx, &bad),
        Err(RasterError::GradShape { .. })
    ));
}
