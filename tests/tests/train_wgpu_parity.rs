//! Training parity of the engines: the same short run on the `tiny`
//! synthetic city (quarter resolution, priors on, densification on), once
//! on the CPU engine (the reference) and once on the device-resident wgpu
//! engine (lavapipe in CI), must reach the same test PSNR within 0.05 dB
//! with a Gaussian count within 1 %, and the device engine's steady-state
//! steps must move at most 4 KiB across the bus.
//!
//! The runs cannot be bit-identical: the GPU's float-atomic gradient sums
//! have no fixed order, so the trajectories drift apart by rounding; what
//! must agree is what the optimisation reaches.

mod train_support;

use urbangs_engine::densify::OpacityPruner;
use urbangs_engine::train::engine::{TrainState, TrainingEngine};
use urbangs_engine::train::trainer::{TrainConfig, Trainer, cpu_engine};
use urbangs_engine::train::views::downscale;
use urbangs_wgpu::resident::VIEW_CACHE_BYTES;
use urbangs_wgpu::{DeviceEngine, WgpuRasterizer, test_device};

const ITERATIONS: u64 = 200;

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
    open: impl FnOnce(TrainState) -> Box<dyn TrainingEngine>,
) -> (Trainer, f64) {
    let cfg = config();
    let engine = open(TrainState::new(cfg.adam, d.init.clone(), None));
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

    let (cpu_run, cpu_s) = train(&d, cpu_engine);
    let (gpu_run, gpu_s) = train(&d, |s| {
        Box::new(DeviceEngine::new(&gpu, s, VIEW_CACHE_BYTES).unwrap())
    });

    // Both models are scored by the same (CPU) renderer.
    let cpu_psnr = train_support::mean_psnr(&cpu_run, &d.test);
    let gpu_psnr = train_support::mean_psnr(&gpu_run, &d.test);
    let (cpu_n, gpu_n) = (cpu_run.engine.len(), gpu_run.engine.len());
    let bytes = gpu_run.transfer_bytes_per_step();
    eprintln!(
        "{ITERATIONS} iterations: test PSNR cpu {cpu_psnr:.3} dB ({cpu_n} Gaussians, {cpu_s:.1} s), \
         device {gpu_psnr:.3} dB ({gpu_n} Gaussians, {gpu_s:.1} s, {bytes:?} bytes per steady-state step)"
    );
    assert!(
        (cpu_psnr - gpu_psnr).abs() <= 0.05,
        "test PSNR cpu {cpu_psnr:.3} dB vs device {gpu_psnr:.3} dB"
    );
    assert!(
        (cpu_n as f64 - gpu_n as f64).abs() <= 0.01 * cpu_n as f64,
        "Gaussians: cpu {cpu_n} vs device {gpu_n}"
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
