//! Training parity of the engines: the same short run on the `tiny`
//! synthetic city (quarter resolution, priors on, densification on), once
//! on the CPU engine (the reference) and once on the device-resident wgpu
//! engine (lavapipe in CI), must reach the same test PSNR within 0.05 dB
//! with a Gaussian count within 1 %, and the device engine's steady-state
//! steps must move at most 4 KiB across the bus.
//!
//! The runs cannot be bit-identical: the GPU's float-atomic gradient sums
//! have no fixed order, so the trajectories drift apart by rounding; what
//! must agree is what the optimisation reaches. A single 200-iteration run
//! is itself that noisy: nudging a seventh of the CPU initialisation's
//! coordinates by one part in a million moves its test PSNR over
//! 14.21–14.29 dB, and the device run moves over 14.28–14.31 dB with
//! lavapipe's thread count. The reference is therefore the mean of an
//! ensemble of such rounding-level perturbations of the CPU run, which
//! pins the CPU's answer to about ±0.012 dB (standard error) instead of
//! one draw from a ±0.03 dB spread.

mod train_support;

use urbangs_engine::densify::OpacityPruner;
use urbangs_engine::gaussians::Gaussians;
use urbangs_engine::train::engine::{TrainState, TrainingEngine};
use urbangs_engine::train::trainer::{TrainConfig, Trainer, cpu_engine};
use urbangs_engine::train::views::downscale;
use urbangs_wgpu::resident::VIEW_CACHE_BYTES;
use urbangs_wgpu::{DeviceEngine, WgpuRasterizer, test_device};

const ITERATIONS: u64 = 200;
/// CPU runs in the reference ensemble: the unperturbed one and this many
/// minus one perturbed ones.
const CPU_ENSEMBLE: usize = 6;
/// Relative nudge of the perturbed members' coordinates: rounding level
/// for `f32` positions of order 1–10.
const NUDGE: f32 = 1e-6;

/// Member `k` of the reference ensemble: the initialisation with every
/// seventh coordinate, starting at `k - 1`, scaled by `1 + NUDGE`
/// (member 0 is the initialisation itself).
fn perturbed(init: &Gaussians, k: usize) -> Gaussians {
    let mut g = init.clone();
    if k > 0 {
        for m in g.means.iter_mut().skip(k - 1).step_by(7) {
            *m *= 1.0 + NUDGE;
        }
    }
    g
}

fn config() -> TrainConfig {
    // One densify-and-prune step (at 50; the default floor would schedule
    // none in 200 iterations), with the cap far enough away that the
    // Gaussian count is the densification's own result.
    let mut cfg = TrainConfig {
        iterations: ITERATIONS,
        densify_min_interval: 50,
        ..TrainConfig::default()
    };
    cfg.densify.max_gaussians = 20_000;
    cfg
}

fn train(
    d: &train_support::SynthData,
    init: Gaussians,
    open: impl FnOnce(TrainState) -> Box<dyn TrainingEngine>,
) -> (Trainer, f64) {
    let cfg = config();
    let engine = open(TrainState::new(cfg.adam, init, None));
    let mut t = Trainer::with_engine(cfg, engine, d.extent);
    let mut pruner = OpacityPruner { ratio: 0.0 };
    let t0 = std::time::Instant::now();
    while !t.done() {
        t.step(&d.train, &mut pruner).unwrap();
    }
    (t, t0.elapsed().as_secs_f64())
}

#[test]
fn device_training_reaches_the_cpu_psnr() {
    let Some(device) = test_device() else { return };
    let gpu = WgpuRasterizer::new(device);
    let mut d = train_support::tiny(true);
    d.train = d.train.iter().map(|v| downscale(v, 4)).collect();
    d.test = d.test.iter().map(|v| downscale(v, 4)).collect();

    // Both engines' models are scored by the same (CPU) renderer.
    let mut cpu_psnrs = Vec::new();
    let mut cpu_counts = Vec::new();
    let mut cpu_s = 0.0;
    for k in 0..CPU_ENSEMBLE {
        let (run, s) = train(&d, perturbed(&d.init, k), cpu_engine);
        cpu_psnrs.push(train_support::mean_psnr(&run, &d.test));
        cpu_counts.push(run.engine.len() as f64);
        cpu_s += s;
    }
    let (gpu_run, gpu_s) = train(&d, d.init.clone(), |s| {
        Box::new(DeviceEngine::new(&gpu, s, VIEW_CACHE_BYTES).unwrap())
    });

    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (cpu_psnr, cpu_n) = (mean(&cpu_psnrs), mean(&cpu_counts));
    let (lo, hi) = cpu_psnrs
        .iter()
        .fold((f64::MAX, f64::MIN), |(lo, hi), &p| (lo.min(p), hi.max(p)));
    let gpu_psnr = train_support::mean_psnr(&gpu_run, &d.test);
    let gpu_n = gpu_run.engine.len();
    let bytes = gpu_run.transfer_bytes_per_step();
    eprintln!(
        "{ITERATIONS} iterations: test PSNR cpu {cpu_psnr:.3} dB (mean of {CPU_ENSEMBLE}, \
         {lo:.3}–{hi:.3}; {cpu_n:.0} Gaussians; {:.1} s per run), device {gpu_psnr:.3} dB \
         ({gpu_n} Gaussians, {gpu_s:.1} s, {bytes:?} bytes per steady-state step)",
        cpu_s / CPU_ENSEMBLE as f64
    );
    assert!(
        (cpu_psnr - gpu_psnr).abs() <= 0.05,
        "test PSNR cpu {cpu_psnr:.3} dB (ensemble mean) vs device {gpu_psnr:.3} dB"
    );
    assert!(
        (cpu_n - gpu_n as f64).abs() <= 0.01 * cpu_n,
        "Gaussians: cpu {cpu_n:.0} vs device {gpu_n}"
    );
    let bytes = bytes.expect("the device engine counts its transfers");
    assert!(bytes > 0.0 && bytes <= 4096.0, "{bytes} bytes per step");
    // Training did something.
    let init_psnr = {
        let t = Trainer::new(config(), d.init.clone(), None, d.extent);
        train_support::mean_psnr(&t, &d.test)
    };
    assert!(
        gpu_psnr > init_psnr + 1.0,
        "device run: {gpu_psnr:.2} dB vs {init_psnr:.2} dB at initialisation"
    );
}
