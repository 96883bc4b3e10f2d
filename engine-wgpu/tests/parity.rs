//! Parity of the wgpu engine with the CPU engine (the reference) on the
//! random scenes of the CPU engine's own tests: forward images and
//! statistics, and gradients for every parameter group × output.
//!
//! Tolerances. Both engines run the same f32 formulas in the same order;
//! they differ by the GPU's `exp`/`log`/`sqrt` (a few ulp, Vulkan allows
//! them) and by fused multiply-adds the shader compiler may form, i.e. by
//! ~1e-6 relative per operation. Colour and alpha are sums of ≤ 1 weights,
//! so 1e-4 absolute is ~100× that. Depth `Σwd/A` divides by `n·r`, which
//! the grazing test keeps above 0.05 |r|, so an ulp-level change of the
//! plane terms is amplified ≤ 20× and scaled by the depth (≈ 3 here):
//! 1e-4 · (1 + D̂) absolute. Normals are `Σwn / |Σwn|`: where opposite
//! normals nearly cancel, `|Σwn|` is small and the direction is
//! ill-conditioned, so pixels with `|Σwn| < 1e-2 A` are left out and the
//! rest must agree to 1e-3. A pixel whose α test sits within rounding of
//! 1/255 may flip between engines; at most 0.5% of pixels may differ
//! beyond tolerance (none did on these scenes at the time of writing).
//! Gradients are float-atomic sums in arbitrary order on the GPU: each
//! group must match to 1e-3 relative in aggregate norm.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use urbangs_engine::camera::Camera;
use urbangs_engine::gaussians::Gaussians;
use urbangs_engine::image::ImageF32;
use urbangs_engine::raster::scenes::{camera, random_scene, tilted_camera};
use urbangs_engine::raster::{CpuRasterizer, OutputGrads, Rasterizer, RenderOptions};
use urbangs_wgpu::{WgpuRasterizer, test_device};

fn gpu() -> Option<WgpuRasterizer> {
    test_device().map(WgpuRasterizer::new)
}

struct Case {
    name: &'static str,
    scene: Gaussians,
    cam: Camera,
    opts: RenderOptions,
}

fn cases() -> Vec<Case> {
    let bg = RenderOptions {
        background: [0.2, 0.5, 0.9],
        ..Default::default()
    };
    let median = RenderOptions {
        median_depth: true,
        ..Default::default()
    };
    vec![
        Case {
            name: "colour scene (deg 3, background)",
            scene: random_scene(1, 12, false, 3),
            cam: tilted_camera(40, 32, 40.0),
            opts: bg,
        },
        Case {
            name: "flat scene (deg 1)",
            scene: random_scene(2, 12, true, 1),
            cam: tilted_camera(40, 32, 40.0),
            opts: RenderOptions::default(),
        },
        Case {
            name: "dense layers (deg 0)",
            scene: random_scene(3, 14, true, 0),
            cam: tilted_camera(24, 20, 30.0),
            opts: median.clone(),
        },
        Case {
            name: "200 Gaussians (deg 3, several batches per tile)",
            scene: random_scene(9, 200, true, 3),
            cam: tilted_camera(40, 32, 40.0),
            opts: median,
        },
        Case {
            name: "off-centre camera, partial tiles",
            scene: random_scene(7, 30, true, 2),
            cam: camera(53, 37, 50.0),
            opts: RenderOptions::default(),
        },
    ]
}

/// Fraction of values of `a` and `b` (same shape) differing by more than `tol(i)`.
fn mismatch(a: &ImageF32, b: &ImageF32, tol: impl Fn(usize) -> f32) -> (f64, f32) {
    let mut bad = 0usize;
    let mut worst = 0.0f32;
    for (i, (x, y)) in a.data.iter().zip(&b.data).enumerate() {
        let d = (x - y).abs();
        worst = worst.max(d);
        if d > tol(i) {
            bad += 1;
        }
    }
    (bad as f64 / a.data.len() as f64, worst)
}

#[test]
fn forward_matches_the_cpu_engine() {
    let Some(gpu) = gpu() else { return };
    let cpu = CpuRasterizer;
    for case in cases() {
        let (c, _) = cpu.forward(&case.scene, &case.cam, &case.opts).unwrap();
        let (g, ctx) = gpu.forward(&case.scene, &case.cam, &case.opts).unwrap();
        assert!(ctx.intersections() > 0, "{}: nothing rendered", case.name);
        let check = |what: &str, frac: f64, worst: f32| {
            eprintln!(
                "{}: {what} worst |Δ| {worst:.2e}, {:.2}% beyond tolerance",
                case.name,
                100.0 * frac
            );
            assert!(
                frac <= 0.005,
                "{}: {what}: {:.2}% of values beyond tolerance (worst {worst})",
                case.name,
                100.0 * frac
            );
        };
        let (f, wst) = mismatch(&c.rgb, &g.rgb, |_| 1e-4);
        check("rgb", f, wst);
        let (f, wst) = mismatch(&c.alpha, &g.alpha, |_| 1e-4);
        check("alpha", f, wst);
        let (f, wst) = mismatch(&c.depth, &g.depth, |i| 1e-4 * (1.0 + c.depth.data[i].abs()));
        check("depth", f, wst);
        // Normals: skip ill-conditioned pixels (see the module docs); the
        // CPU's unnormalised sum is not exposed, so |Σwn| is bounded
        // through A (|Σwn| ≤ A) and pixels with tiny A are left out.
        let (f, wst) = mismatch(&c.normal, &g.normal, |i| {
            if c.alpha.data[i / 3] < 1e-2 {
                f32::INFINITY
            } else {
                1e-3
            }
        });
        check("normal", f, wst);
        if let (Some(cm), Some(gm)) = (&c.median_depth, &g.median_depth) {
            let (f, wst) = mismatch(cm, gm, |i| 1e-4 * (1.0 + cm.data[i].abs()));
            check("median depth", f, wst);
        }
        let n = case.scene.len();
        let hit_diff: u32 = (0..n)
            .map(|i| c.stats.hits[i].abs_diff(g.stats.hits[i]))
            .sum();
        let hit_total: u32 = c.stats.hits.iter().sum();
        assert!(hit_total > 0);
        assert!(
            hit_diff as f64 <= 0.005 * hit_total as f64,
            "{}: hits differ by {hit_diff} of {hit_total}",
            case.name
        );
        for i in 0..n {
            let (a, b) = (c.stats.significance[i], g.stats.significance[i]);
            assert!(
                (a - b).abs() <= 1e-3 * (1.0 + a.abs()),
                "{}: significance[{i}] {a} vs {b}",
                case.name
            );
            let (a, b) = (c.stats.radii[i], g.stats.radii[i]);
            assert!(
                (a - b).abs() <= 1e-4 * (1.0 + a.abs()),
                "{}: radius[{i}] {a} vs {b}",
                case.name
            );
        }
    }
}

fn random_image(seed: u64, w: usize, h: usize, c: usize) -> ImageF32 {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let data = (0..w * h * c)
        .map(|_| rng.random_range(-1.0..1.0f32))
        .collect();
    ImageF32::from_vec(w, h, c, data)
}

fn rel_err(a: &[f32], b: &[f32]) -> f64 {
    let (mut d2, mut r2) = (0.0f64, 0.0f64);
    for (x, y) in a.iter().zip(b) {
        d2 += ((x - y) as f64).powi(2);
        r2 += (*x as f64).powi(2);
    }
    (d2 / r2.max(1e-30)).sqrt()
}

#[test]
fn gradients_match_the_cpu_engine() {
    let Some(gpu) = gpu() else { return };
    gradient_parity(&gpu);
}

/// The portable float-atomic path (compare-exchange on `atomic<u32>`),
/// forced even where the adapter has SHADER_FLOAT32_ATOMIC.
#[test]
fn gradients_match_with_compare_exchange_atomics() {
    let Some(mut dev) = test_device() else { return };
    dev.float32_atomics = false;
    gradient_parity(&WgpuRasterizer::new(dev));
}

fn gradient_parity(gpu: &WgpuRasterizer) {
    let cpu = CpuRasterizer;
    let mut worst = 0.0f64;
    for case in cases() {
        let (w, h) = (
            case.cam.intrinsics.width as usize,
            case.cam.intrinsics.height as usize,
        );
        let (_, cctx) = cpu.forward(&case.scene, &case.cam, &case.opts).unwrap();
        let (_, gctx) = gpu.forward(&case.scene, &case.cam, &case.opts).unwrap();
        // Each output alone, then all together.
        let all = OutputGrads {
            rgb: Some(random_image(1, w, h, 3)),
            alpha: Some(random_image(2, w, h, 1)),
            depth: Some(random_image(3, w, h, 1)),
            normal: Some(random_image(4, w, h, 3)),
        };
        let singles = [
            (
                "rgb",
                OutputGrads {
                    rgb: all.rgb.clone(),
                    ..Default::default()
                },
            ),
            (
                "alpha",
                OutputGrads {
                    alpha: all.alpha.clone(),
                    ..Default::default()
                },
            ),
            (
                "depth",
                OutputGrads {
                    depth: all.depth.clone(),
                    ..Default::default()
                },
            ),
            (
                "normal",
                OutputGrads {
                    normal: all.normal.clone(),
                    ..Default::default()
                },
            ),
            ("all", all),
        ];
        for (out, og) in &singles {
            let a = cpu.backward(&case.scene, &cctx, og).unwrap();
            let b = gpu.backward(&case.scene, &gctx, og).unwrap();
            for (name, x, y) in [
                ("means", &a.means, &b.means),
                ("log_scales", &a.log_scales, &b.log_scales),
                ("quats", &a.quats, &b.quats),
                ("opacity_logits", &a.opacity_logits, &b.opacity_logits),
                ("sh", &a.sh, &b.sh),
                ("means2d", &a.means2d, &b.means2d),
            ] {
                let e = rel_err(x, y);
                worst = worst.max(e);
                assert!(
                    e <= 1e-3,
                    "{}: ∂{out}/∂{name} relative error {e:.2e} (cpu norm {:.3e})",
                    case.name,
                    x.iter().map(|v| (*v as f64).powi(2)).sum::<f64>().sqrt()
                );
            }
        }
    }
    eprintln!("worst gradient relative error (aggregate norm per group): {worst:.2e}");
}

#[test]
fn chunked_parameters_render_and_differentiate_the_same() {
    let Some(gpu) = gpu() else { return };
    let Some(dev) = test_device() else { return };
    let chunked = WgpuRasterizer::new(dev).with_chunk_cap(7);
    let scene = random_scene(9, 200, true, 3);
    let cam = tilted_camera(40, 32, 40.0);
    let opts = RenderOptions::default();
    let (a, actx) = gpu.forward(&scene, &cam, &opts).unwrap();
    let (b, bctx) = chunked.forward(&scene, &cam, &opts).unwrap();
    assert_eq!(a.rgb, b.rgb, "chunking changed the image");
    assert_eq!(a.stats.hits, b.stats.hits);
    let og = OutputGrads {
        rgb: Some(random_image(5, 40, 32, 3)),
        ..Default::default()
    };
    let ga = gpu.backward(&scene, &actx, &og).unwrap();
    let gb = chunked.backward(&scene, &bctx, &og).unwrap();
    assert!(rel_err(&ga.means, &gb.means) < 1e-5);
    assert!(rel_err(&ga.sh, &gb.sh) < 1e-5);
}

#[test]
fn bad_inputs_are_errors_and_empty_scenes_render_the_background() {
    let Some(gpu) = gpu() else { return };
    let cam = camera(20, 18, 30.0);
    let opts = RenderOptions {
        background: [0.1, 0.2, 0.3],
        ..Default::default()
    };
    let empty = Gaussians::empty(1);
    let (o, ctx) = gpu.forward(&empty, &cam, &opts).unwrap();
    assert!(o.rgb.data.chunks(3).all(|p| p == [0.1, 0.2, 0.3]));
    assert_eq!(ctx.intersections(), 0);
    let scene = random_scene(11, 3, false, 1);
    let bad = RenderOptions {
        sh_degree: Some(2),
        ..Default::default()
    };
    assert!(gpu.forward(&scene, &cam, &bad).is_err());
    let (_, ctx) = gpu.forward(&scene, &cam, &opts).unwrap();
    let wrong = OutputGrads {
        rgb: Some(ImageF32::zeros(3, 3, 3)),
        ..Default::default()
    };
    assert!(gpu.backward(&scene, &ctx, &wrong).is_err());
}
