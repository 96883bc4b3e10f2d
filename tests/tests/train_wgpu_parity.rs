//! Training parity of the two engines: the same short run on the `tiny`
//! synthetic city (quarter resolution, priors on, densification on), once
//! with the CPU rasteriser and once with the wgpu one (lavapipe in CI),
//! must reach the same test PSNR within 0.3 dB (issue #11).
//!
//! The runs cannot be bit-identical: the GPU's float-atomic gradient sums
//! have no fixed order, so the trajectories drift apart by rounding; what
//! must agree is what the optimisation reaches.

mod train_support;

use urbangs_engine::densify::OpacityPruner;
use urbangs_engine::raster::{CpuRasterizer, Rasterizer};
use urbangs_engine::train::engine::TrainState;
use urbangs_engine::train::host::HostEngine;
use urbangs_engine::train::trainer::{TrainConfig, Trainer};
use urbangs_engine::train::views::downscale;
use urbangs_wgpu::{WgpuRasterizer, test_device};

const ITERATIONS: u64 = 200;

fn train<R: Rasterizer + 'static>(raster: R, d: &train_support::SynthData) -> Trainer {
    let mut cfg = TrainConfig {
        iterations: ITERATIONS,
        ..TrainConfig::default()
    };
    cfg.densify.max_gaussians = 6000;
    let state = TrainState::new(cfg.adam, d.init.clone(), None);
    let engine = Box::new(HostEngine::new(raster, "under test", state));
    let mut t = Trainer::with_engine(cfg, engine, d.extent);
    let mut pruner = OpacityPruner { ratio: 0.0 };
    while !t.done() {
        t.step(&d.train, &mut pruner).unwrap();
    }
    t
}

#[test]
fn wgpu_training_reaches_the_cpu_psnr() {
    let Some(device) = test_device() else { return };
    let gpu = WgpuRasterizer::new(device);
    let mut d = train_support::tiny(true);
    d.train = d.train.iter().map(|v| downscale(v, 4)).collect();
    d.test = d.test.iter().map(|v| downscale(v, 4)).collect();

    let t0 = std::time::Instant::now();
    let cpu_run = train(CpuRasterizer, &d);
    let cpu_s = t0.elapsed().as_secs_f64();
    let t0 = std::time::Instant::now();
    let gpu_run = train(gpu, &d);
    let gpu_s = t0.elapsed().as_secs_f64();

    // Both models are scored by the same (CPU) renderer.
    let cpu_psnr = train_support::mean_psnr(&cpu_run, &d.test);
    let gpu_psnr = train_support::mean_psnr(&gpu_run, &d.test);
    eprintln!(
        "{ITERATIONS} iterations: test PSNR cpu {cpu_psnr:.3} dB ({} Gaussians, {cpu_s:.1} s), \
         wgpu {gpu_psnr:.3} dB ({} Gaussians, {gpu_s:.1} s)",
        cpu_run.engine.len(),
        gpu_run.engine.len()
    );
    assert!(
        (cpu_psnr - gpu_psnr).abs() <= 0.3,
        "test PSNR cpu {cpu_psnr:.3} dB vs wgpu {gpu_psnr:.3} dB"
    );
    // Training did something on both engines.
    let init_psnr = {
        let t = Trainer::new(TrainConfig::default(), d.init.clone(), None, d.extent);
        train_support::mean_psnr(&t, &d.test)
    };
    assert!(
        gpu_psnr > init_psnr + 1.0,
        "wgpu run: {gpu_psnr:.2} dB vs {init_psnr:.2} dB at initialisation"
    );
}
