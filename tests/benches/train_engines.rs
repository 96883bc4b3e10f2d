//! Training steps per second of the training engines (not a test): the CPU
//! engine, the wgpu rasteriser under the host loop (losses, Adam and
//! density control on the CPU, images and gradients read back every step)
//! and the device-resident wgpu engine, on the same run.
//!
//! ```text
//! cargo bench -p urbangs-tests --bench train_engines -- tiny [ITERATIONS] [ENGINES]
//! cargo bench -p urbangs-tests --bench train_engines -- SCENE [ITERATIONS] [ENGINES]
//! ```
//! `tiny` is the synthetic tiny city at quarter resolution with priors and
//! densification (the run of `tests/tests/train_wgpu_parity.rs`); `SCENE`
//! a scene artifact directory (e.g. lund_door imported at resolution 4:
//! 323×483), trained prior-free from its sparse points. `ENGINES` is a
//! comma list of `cpu`, `host`, `device` (default all). Prints per engine
//! the wall and process CPU time of the training loop, steps/s, the
//! final Gaussian count, the held-out PSNR (CPU renderer) and the
//! device engine's bytes per steady-state step.

#[path = "../tests/train_support/mod.rs"]
mod train_support;

use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use urbangs_artifacts::scene::{Scene, Split};
use urbangs_engine::bench::cpu_seconds;
use urbangs_engine::densify::OpacityPruner;
use urbangs_engine::train::engine::{TrainState, TrainingEngine};
use urbangs_engine::train::host::HostEngine;
use urbangs_engine::train::init;
use urbangs_engine::train::trainer::{TrainConfig, TrainView, Trainer, cpu_engine};
use urbangs_engine::train::views::downscale;
use urbangs_wgpu::resident::VIEW_CACHE_BYTES;
use urbangs_wgpu::{DeviceEngine, GpuDevice, WgpuRasterizer};

struct Data {
    name: String,
    train: Vec<TrainView>,
    test: Vec<TrainView>,
    init: urbangs_engine::gaussians::Gaussians,
    extent: f64,
}

fn tiny() -> Data {
    let mut d = train_support::tiny(true);
    d.train = d.train.iter().map(|v| downscale(v, 4)).collect();
    d.test = d.test.iter().map(|v| downscale(v, 4)).collect();
    Data {
        name: "tiny city, 1/4 resolution, priors".into(),
        train: d.train,
        test: d.test,
        init: d.init,
        extent: d.extent,
    }
}

fn scene(dir: &Path) -> anyhow::Result<Data> {
    let scene = Scene::read(dir).with_context(|| format!("reading {}", dir.display()))?;
    let load = |split| -> anyhow::Result<Vec<TrainView>> {
        scene
            .split_indices(split)
            .into_iter()
            .map(|i| {
                let v = &scene.views()[i];
                Ok(TrainView {
                    name: v.name.clone(),
                    camera: v.camera,
                    image: scene.load_image(i)?,
                    mask: None,
                    prior_normal: None,
                    prior_inv_depth: None,
                })
            })
            .collect()
    };
    let train = load(Split::Train)?;
    let test = load(Split::Test)?;
    let cols: Vec<[f32; 3]> = scene
        .points
        .rgb
        .iter()
        .map(|c| c.map(|v| v as f32 / 255.0))
        .collect();
    let init = init::from_points(&scene.points.xyz, &cols, 3);
    let cams: Vec<_> = train.iter().map(|v| v.camera).collect();
    let k = &train[0].camera.intrinsics;
    Ok(Data {
        name: format!(
            "{} ({}x{}, {} views, no priors)",
            dir.display(),
            k.width,
            k.height,
            train.len()
        ),
        extent: init::scene_extent(&cams),
        train,
        test,
        init,
    })
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let which = args.first().map_or("tiny", String::as_str);
    let iterations: u64 = args.get(1).map_or(Ok(200), |s| s.parse())?;
    let engines: Vec<String> = args
        .get(2)
        .map_or("cpu,host,device", String::as_str)
        .split(',')
        .map(str::to_string)
        .collect();
    let data = if which == "tiny" {
        tiny()
    } else {
        scene(Path::new(which))?
    };
    let dev = GpuDevice::open(None).map_err(anyhow::Error::msg)?;
    println!(
        "{}: {} training views, {} Gaussians at start, {iterations} iterations; wgpu adapter {}; {} rayon threads",
        data.name,
        data.train.len(),
        data.init.len(),
        dev.info.name,
        rayon::current_num_threads()
    );
    let gpu = WgpuRasterizer::new(dev);
    println!("| engine | wall s | CPU s | steps/s | Gaussians | test PSNR dB | bytes/step |");
    println!("|---|---|---|---|---|---|---|");
    for engine in &engines {
        let mut cfg = TrainConfig {
            iterations,
            ..TrainConfig::default()
        };
        cfg.densify.max_gaussians = 6000.max(3 * data.init.len());
        let state = TrainState::new(cfg.adam, data.init.clone(), None);
        let e: Box<dyn TrainingEngine> = match engine.as_str() {
            "cpu" => cpu_engine(state),
            "host" => Box::new(HostEngine::new(gpu.clone(), "wgpu host loop", state)),
            "device" => Box::new(DeviceEngine::new(&gpu, state, VIEW_CACHE_BYTES)?),
            other => anyhow::bail!("unknown engine {other}: cpu, host or device"),
        };
        let mut t = Trainer::with_engine(cfg, e, data.extent);
        let mut pruner = OpacityPruner { ratio: 0.0 };
        let (w0, c0) = (Instant::now(), cpu_seconds());
        while !t.done() {
            t.step(&data.train, &mut pruner)?;
        }
        let (wall, cpu) = (w0.elapsed().as_secs_f64(), cpu_seconds() - c0);
        println!(
            "| {} | {wall:.1} | {cpu:.1} | {:.2} | {} | {:.3} | {} |",
            t.engine.describe(),
            iterations as f64 / wall,
            t.engine.len(),
            train_support::mean_psnr(&t, &data.test),
            t.transfer_bytes_per_step()
                .map_or("–".to_string(), |b| format!("{b:.0}"))
        );
    }
    Ok(())
}
