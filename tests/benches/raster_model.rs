//! Rasteriser timings on a trained model (not a test): the synthetic
//! workloads of `cargo bench -p urbangs-engine --bench raster` are far
//! lighter than what training renders (a run starts from large, faint
//! Gaussians, so pixels see hundreds of them), so speed work is measured
//! here on the real thing.
//!
//! ```text
//! cargo bench -p urbangs-tests --bench raster_model -- MODEL SCENE [VIEWS] [REPS]
//! ```
//! `MODEL` is a model artifact directory, `.safetensors`/`.ply`, or a
//! trainer `checkpoint.bin` (mid-training state; rendered at SH degree
//! `URBANGS_BENCH_SH`, default the model's); `SCENE` the scene artifact
//! whose training views are the cameras; `VIEWS` how many of them (default
//! 3); `REPS` timed forward + backward passes per view (default 3).
//! Prints per view the tile entries, the Gaussian–pixel pairs inside the
//! culling rectangles and the median wall and CPU times.

use std::path::Path;

use anyhow::{Context, bail};
use urbangs_artifacts::model::load_any;
use urbangs_artifacts::scene::{Scene, Split};
use urbangs_engine::bench::{Workload, random_output_grads, time_forward_backward};
use urbangs_engine::gaussians::Gaussians;
use urbangs_engine::raster::{CpuRasterizer, Rasterizer, RenderOptions};
use urbangs_engine::train::checkpoint::{Buffer, decode};

/// The model of a trainer checkpoint (its parameter buffers).
fn checkpoint_model(path: &Path) -> anyhow::Result<Gaussians> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let (meta, buffers): (serde_json::Value, _) = decode(&bytes)?;
    let mut g = Gaussians::empty(meta["sh_degree"].as_u64().unwrap_or(0) as u32);
    for (name, buf) in buffers {
        let Buffer::F32(v) = buf else { continue };
        match name.as_str() {
            "means" => g.means = v,
            "log_scales" => g.log_scales = v,
            "quats" => g.quats = v,
            "opacity_logits" => g.opacity_logits = v,
            "sh" => g.sh = v,
            _ => {}
        }
    }
    g.validate().map_err(anyhow::Error::msg)?;
    Ok(g)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let [model, scene, rest @ ..] = args.as_slice() else {
        bail!("usage: raster_model MODEL SCENE [VIEWS] [REPS]");
    };
    let views: usize = rest.first().map_or(Ok(3), |s| s.parse())?;
    let reps: usize = rest.get(1).map_or(Ok(3), |s| s.parse())?;
    let model = Path::new(model);
    let gaussians = if model.extension().is_some_and(|e| e == "bin") {
        checkpoint_model(model)?
    } else {
        load_any(model)?
    };
    let sh = std::env::var("URBANGS_BENCH_SH")
        .ok()
        .map(|s| s.parse::<u32>())
        .transpose()?;
    let scene = Scene::read(Path::new(scene))?;
    println!(
        "{} Gaussians, SH degree {:?}, {} threads",
        gaussians.len(),
        sh.unwrap_or(gaussians.sh_degree),
        rayon::current_num_threads()
    );
    println!("| view | image | entries | pairs (M) | fwd ms | bwd ms | fwd CPU ms | bwd CPU ms |");
    println!("|---|---|---|---|---|---|---|---|");
    let opts = RenderOptions {
        sh_degree: sh,
        ..RenderOptions::default()
    };
    let (mut fwd, mut bwd) = (0.0, 0.0);
    for &v in scene.split_indices(Split::Train).iter().take(views) {
        let view = &scene.views()[v];
        let work = Workload {
            name: view.name.clone(),
            gaussians: gaussians.clone(),
            camera: view.camera,
            max_reps: usize::MAX,
        };
        let (_, ctx) = CpuRasterizer.forward(&work.gaussians, &work.camera, &opts)?;
        let grads = random_output_grads(&work.camera, 1);
        let t = time_forward_backward(&CpuRasterizer, &work, &grads, reps, &opts)?;
        let k = &view.camera.intrinsics;
        println!(
            "| {} | {}×{} | {} | {:.1} | {:.0} | {:.0} | {:.0} | {:.0} |",
            view.name,
            k.width,
            k.height,
            ctx.intersections(),
            ctx.pixel_pairs() as f64 / 1e6,
            t.forward_ms,
            t.backward_ms,
            t.forward_cpu_ms,
            t.backward_cpu_ms
        );
        fwd += t.forward_cpu_ms;
        bwd += t.backward_cpu_ms;
    }
    println!("CPU ms summed over views: forward {fwd:.0}, backward {bwd:.0}");
    Ok(())
}
