//! Parity of the device objective (`urbangs_wgpu::loss`) with the CPU
//! objective (`urbangs_engine::loss::objective::evaluate`, the reference)
//! on random maps: every term's value and the gradients with respect to
//! the rendered colour, depth and normal, with masked pixels, sky and
//! invalid priors (zero, negative and NaN inverse depths, zero and NaN
//! normals), pixels below the coverage threshold, both SSIM conventions,
//! with and without priors, confidence and geometry.
//!
//! Both sides run the same f32 formulas in the same order; they differ by
//! the shader compiler's fused multiply-adds and the GPU's `exp`/`sqrt`
//! (a few ulp) and by the order of the sums (a tree on the device, a
//! sequence in f64 on the CPU), so values must agree to 1e-4 relative and
//! every gradient entry to 1e-4 of the largest entry of its map.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use urbangs_engine::camera::Intrinsics;
use urbangs_engine::image::ImageF32;
use urbangs_engine::loss::inverse_depth::{Confidence, InvDepthUnits};
use urbangs_engine::loss::objective::{self, LossConfig, LossInputs, LossOutput, Priors};
use urbangs_engine::loss::ssim::SsimConvention;
use urbangs_wgpu::test_device;

const W: usize = 64;
const H: usize = 48;

struct Maps {
    rgb: ImageF32,
    alpha: ImageF32,
    depth: ImageF32,
    normal: ImageF32,
    target: ImageF32,
    k: Intrinsics,
    mask: Vec<bool>,
    prior_normal: ImageF32,
    prior_inv: ImageF32,
}

fn unit(v: [f32; 3]) -> [f32; 3] {
    let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    v.map(|x| x / l)
}

fn maps(seed: u64) -> Maps {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = W * H;
    let mut r = |lo: f32, hi: f32| rng.random_range(lo..hi);
    let rgb: Vec<f32> = (0..3 * n).map(|_| r(0.0, 1.0)).collect();
    // The target correlates with the rendering, as in training.
    let target: Vec<f32> = rgb
        .iter()
        .map(|&c| (c + r(-0.3, 0.3)).clamp(0.0, 1.0))
        .collect();
    let alpha: Vec<f32> = (0..n).map(|_| r(0.2, 1.0)).collect();
    let depth: Vec<f32> = (0..n)
        .map(|p| {
            let (x, y) = ((p % W) as f32, (p / W) as f32);
            3.0 + 0.5 * (0.2 * x).sin() + 0.3 * (0.15 * y).cos() + r(-0.05, 0.05)
        })
        .collect();
    let normal: Vec<f32> = (0..n)
        .flat_map(|_| unit([r(-0.5, 0.5), r(-0.5, 0.5), -1.0]))
        .collect();
    let mut prior_normal: Vec<f32> = (0..n)
        .flat_map(|_| unit([r(-0.5, 0.5), r(-0.5, 0.5), -1.0]))
        .collect();
    let mut prior_inv: Vec<f32> = depth
        .iter()
        .map(|d| 1.0 / (d * (1.0 + r(-0.1, 0.1))))
        .collect();
    let mut mask = vec![true; n];
    for p in 0..n {
        match r(0.0, 1.0) {
            u if u < 0.05 => mask[p] = false,
            u if u < 0.08 => prior_inv[p] = 0.0, // sky
            u if u < 0.09 => prior_inv[p] = -1.0,
            u if u < 0.10 => prior_inv[p] = f32::NAN,
            u if u < 0.12 => prior_normal[3 * p..3 * p + 3].fill(0.0),
            u if u < 0.13 => prior_normal[3 * p] = f32::NAN,
            _ => {}
        }
    }
    Maps {
        rgb: ImageF32::from_vec(W, H, 3, rgb),
        alpha: ImageF32::from_vec(W, H, 1, alpha),
        depth: ImageF32::from_vec(W, H, 1, depth),
        normal: ImageF32::from_vec(W, H, 3, normal),
        target: ImageF32::from_vec(W, H, 3, target),
        k: Intrinsics {
            width: W as u32,
            height: H as u32,
            fx: 60.0,
            fy: 58.0,
            cx: 31.7,
            cy: 24.4,
        },
        mask,
        prior_normal: ImageF32::from_vec(W, H, 3, prior_normal),
        prior_inv: ImageF32::from_vec(W, H, 1, prior_inv),
    }
}

fn inputs<'a>(m: &'a Maps, priors: bool, mask: bool, geometry: bool) -> LossInputs<'a> {
    LossInputs {
        rgb: &m.rgb,
        alpha: &m.alpha,
        depth: &m.depth,
        normal: &m.normal,
        target: &m.target,
        intrinsics: &m.k,
        mask: mask.then_some(&m.mask[..]),
        priors: if priors {
            Priors {
                normal: Some(&m.prior_normal),
                inv_depth: Some(&m.prior_inv),
            }
        } else {
            Priors::default()
        },
        geometry,
        log_scales: None,
    }
}

fn close(a: f64, b: f64) -> bool {
    (a.is_nan() && b.is_nan()) || (a - b).abs() <= 1e-4 * b.abs().max(1e-6)
}

/// Worst entry difference relative to the largest entry of `want`.
fn map_error(got: &ImageF32, want: &ImageF32) -> f64 {
    let scale = want.data.iter().fold(0f32, |m, v| m.max(v.abs())) as f64;
    let worst = got
        .data
        .iter()
        .zip(&want.data)
        .fold(0f64, |m, (a, b)| m.max((a - b).abs() as f64));
    if scale == 0.0 { worst } else { worst / scale }
}

fn compare(name: &str, got: &LossOutput, want: &LossOutput) {
    assert_eq!(
        got.active.describe(),
        want.active.describe(),
        "{name}: active terms"
    );
    let (g, w) = (&got.terms, &want.terms);
    for (term, a, b) in [
        ("l1", g.l1, w.l1),
        ("ssim", g.ssim, w.ssim),
        ("rgb", g.rgb, w.rgb),
        ("normal", g.normal, w.normal),
        ("dnormal", g.dnormal, w.dnormal),
        ("inv_depth", g.inv_depth, w.inv_depth),
        ("total", g.total, w.total),
    ] {
        eprintln!("{name}: {term} device {a:.9} cpu {b:.9}");
        assert!(close(a, b), "{name}: {term}: device {a} vs cpu {b}");
    }
    let e = map_error(&got.grad_rgb, &want.grad_rgb);
    eprintln!("{name}: grad rgb error {e:.2e}");
    assert!(e <= 1e-4, "{name}: rgb gradient error {e:.2e}");
    for (what, a, b) in [
        ("depth", &got.grad_depth, &want.grad_depth),
        ("normal", &got.grad_normal, &want.grad_normal),
    ] {
        match (a, b) {
            (Some(a), Some(b)) => {
                assert!(
                    b.data.iter().any(|&v| v != 0.0),
                    "{name}: {what}: no gradient"
                );
                let e = map_error(a, b);
                eprintln!("{name}: grad {what} error {e:.2e}");
                assert!(e <= 1e-4, "{name}: {what} gradient error {e:.2e}");
            }
            (None, None) => {}
            _ => panic!("{name}: {what} gradient present on one engine only"),
        }
    }
}

#[test]
fn device_objective_matches_the_cpu_objective() {
    let Some(dev) = test_device() else { return };
    let m = maps(1);
    let no_conf = LossConfig {
        confidence: Confidence {
            enabled: false,
            ..Confidence::default()
        },
        lambda_dssim: 0.5,
        ssim: SsimConvention::Valid,
        ..LossConfig::default()
    };
    let rgb_only = LossConfig {
        lambda_dssim: 0.0,
        ..LossConfig::default()
    };
    let conf = LossConfig {
        confidence: Confidence {
            enabled: true,
            ..Confidence::default()
        },
        ..LossConfig::default()
    };
    // L_id as the paper prints it: reciprocal scene units, its w_d rule.
    let paper_id = LossConfig {
        inv_depth_units: InvDepthUnits::Absolute,
        confidence: Confidence {
            enabled: true,
            min_slope: 0.0,
            ..Confidence::default()
        },
        ..LossConfig::default()
    };
    for (name, cfg, priors, mask, geometry) in [
        ("priors, mask, confidence", conf, true, true, true),
        (
            "priors, mask (defaults)",
            LossConfig::default(),
            true,
            true,
            true,
        ),
        (
            "no priors (self-supervised L_dn)",
            LossConfig::default(),
            false,
            false,
            true,
        ),
        ("no confidence, valid SSIM", no_conf, true, true, true),
        ("the paper's L_id", paper_id, true, true, true),
        ("geometry off", LossConfig::default(), true, true, false),
        ("L1 only", rgb_only, false, false, false),
    ] {
        let inp = inputs(&m, priors, mask, geometry);
        let want = objective::evaluate(&cfg, &inp).unwrap();
        let got = urbangs_wgpu::loss::evaluate(&dev, &cfg, &inp).unwrap();
        compare(name, &got, &want);
    }
}
