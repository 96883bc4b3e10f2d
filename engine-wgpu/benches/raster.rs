//! Both engines on the raster benchmark's workloads (the same scenes as
//! `cargo bench -p urbangs-engine --bench raster`, from
//! `urbangs_engine::raster::scenes`):
//! `cargo bench -p urbangs-wgpu --bench raster [-- --quick] [FILTER] [--device N]`.
//!
//! Prints per workload and engine the median forward and backward wall
//! times and the process CPU time they took (lavapipe runs on the CPU
//! too, so on a loaded machine CPU time is the fairer figure), and which
//! engine was faster. `--gpu-only` skips the CPU engine.

use urbangs_engine::bench::{random_output_grads, time_forward_backward, workloads};
use urbangs_engine::raster::{CpuRasterizer, RenderOptions};
use urbangs_wgpu::{GpuDevice, WgpuRasterizer};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let quick = args.iter().any(|a| a == "--quick");
    let gpu_only = args.iter().any(|a| a == "--gpu-only");
    let device = args
        .iter()
        .position(|a| a == "--device")
        .and_then(|i| args.get(i + 1))
        .map(|s| s.parse::<usize>().expect("--device takes an adapter index"));
    let filter = args
        .iter()
        .enumerate()
        .find(|(i, a)| !a.starts_with('-') && (*i == 0 || args[i - 1] != "--device"))
        .map(|(_, a)| a.clone());
    let reps = if quick { 3 } else { 7 };
    let dev = match GpuDevice::open(device) {
        Ok(d) => d,
        Err(e) => {
            eprintln!("no wgpu adapter: {e}");
            return;
        }
    };
    println!(
        "wgpu adapter: {} ({}, {}); rayon threads: {}; medians of {reps} runs",
        dev.info.name,
        dev.info.device_type,
        dev.info.driver,
        rayon::current_num_threads()
    );
    let gpu = WgpuRasterizer::new(dev);
    println!(
        "| workload             | Gaussians | image     | engine | fwd ms   | bwd ms   | total ms | fwd cpu  | bwd cpu  |"
    );
    println!(
        "|----------------------|-----------|-----------|--------|----------|----------|----------|----------|----------|"
    );
    for work in workloads(filter.as_deref()) {
        let grads = random_output_grads(&work.camera, 1);
        let mut rows = Vec::new();
        if !gpu_only {
            rows.push((
                "cpu",
                time_forward_backward(
                    &CpuRasterizer,
                    &work,
                    &grads,
                    reps,
                    &RenderOptions::default(),
                ),
            ));
        }
        rows.push((
            "wgpu",
            time_forward_backward(&gpu, &work, &grads, reps, &RenderOptions::default()),
        ));
        let (w, h) = (work.camera.intrinsics.width, work.camera.intrinsics.height);
        for (engine, timing) in rows {
            match timing {
                Ok(t) => println!(
                    "| {:<20} | {:>9} | {:>9} | {engine:<6} | {:>8.1} | {:>8.1} | {:>8.1} | {:>8.1} | {:>8.1} |",
                    work.name,
                    work.gaussians.len(),
                    format!("{w}x{h}"),
                    t.forward_ms,
                    t.backward_ms,
                    t.forward_ms + t.backward_ms,
                    t.forward_cpu_ms,
                    t.backward_cpu_ms,
                ),
                Err(e) => println!("| {:<20} | {engine}: {e} |", work.name),
            }
        }
    }
}
