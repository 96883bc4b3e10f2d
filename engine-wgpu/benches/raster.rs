//! Both engines on the raster benchmark's workloads (the same scenes as
//! `cargo bench -p urbangs-engine --bench raster`, from
//! `urbangs_engine::raster::scenes`):
//! `cargo bench -p urbangs-wgpu --bench raster [-- --quick] [FILTER] [--device N]`.
//!
//! Prints per workload and engine the median forward and backward wall
//! times and the process CPU time they took (lavapipe runs on the CPU
//! too, so on a loaded machine CPU time is the fairer figure), and which
//! engine was faster. `--gpu-only` skips the CPU engine.

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use urbangs_engine::camera::Camera;
use urbangs_engine::gaussians::Gaussians;
use urbangs_engine::image::ImageF32;
use urbangs_engine::raster::scenes::{bench_camera, door_scene, frustum_scene};
use urbangs_engine::raster::{CpuRasterizer, OutputGrads, Rasterizer, RenderOptions};
use urbangs_wgpu::{GpuDevice, WgpuRasterizer};

fn cpu_seconds() -> f64 {
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: getrusage writes into the struct we own.
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 * 1e-6;
    t(u.ru_utime) + t(u.ru_stime)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

/// Median (fwd ms, bwd ms, fwd CPU ms, bwd CPU ms).
fn time<R: Rasterizer>(
    r: &R,
    g: &Gaussians,
    cam: &Camera,
    grads: &OutputGrads,
    reps: usize,
) -> (f64, f64, f64, f64) {
    let opts = RenderOptions::default();
    let (_, ctx) = r.forward(g, cam, &opts).unwrap();
    r.backward(g, &ctx, grads).unwrap();
    let (mut tf, mut tb, mut cf, mut cb) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for _ in 0..reps {
        let (c0, t0) = (cpu_seconds(), Instant::now());
        let (out, ctx) = r.forward(g, cam, &opts).unwrap();
        let (c1, t1) = (cpu_seconds(), Instant::now());
        let gg = r.backward(g, &ctx, grads).unwrap();
        let (c2, t2) = (cpu_seconds(), Instant::now());
        std::hint::black_box((&out, &gg));
        tf.push((t1 - t0).as_secs_f64() * 1e3);
        tb.push((t2 - t1).as_secs_f64() * 1e3);
        cf.push((c1 - c0) * 1e3);
        cb.push((c2 - c1) * 1e3);
    }
    (median(tf), median(tb), median(cf), median(cb))
}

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
    let want = |n: &str| filter.as_deref().is_none_or(|f| n.contains(f));
    let mut work: Vec<(String, Gaussians, Camera)> = Vec::new();
    for (n, name) in [
        (11_384, "lund_door-like 11k"),
        (40_000, "lund_door-like 40k"),
    ] {
        if want(name) {
            let (g, cam) = door_scene(n, 3);
            work.push((name.to_string(), g, cam));
        }
    }
    for (n, w, h) in [
        (200_000, 320, 240),
        (100_000, 320, 240),
        (100_000, 1280, 720),
        (1_000_000, 320, 240),
        (1_000_000, 1280, 720),
    ] {
        let name = format!("frustum {}k", n / 1000);
        if want(&name) {
            let cam = bench_camera(w, h, w as f64 * 0.8);
            work.push((name, frustum_scene(n, &cam, 7), cam));
        }
    }
    for (name, g, cam) in &work {
        let (w, h) = (
            cam.intrinsics.width as usize,
            cam.intrinsics.height as usize,
        );
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut img = |c: usize| {
            ImageF32::from_vec(
                w,
                h,
                c,
                (0..w * h * c)
                    .map(|_| rng.random_range(-1.0..1.0))
                    .collect(),
            )
        };
        let grads = OutputGrads {
            rgb: Some(img(3)),
            alpha: Some(img(1)),
            depth: Some(img(1)),
            normal: Some(img(3)),
        };
        let reps = if g.len() >= 1_000_000 {
            reps.min(3)
        } else {
            reps
        };
        let mut rows = Vec::new();
        if !gpu_only {
            rows.push(("cpu", time(&CpuRasterizer, g, cam, &grads, reps)));
        }
        rows.push(("wgpu", time(&gpu, g, cam, &grads, reps)));
        for (engine, (f, b, cf, cb)) in &rows {
            println!(
                "| {name:<20} | {:>9} | {:>9} | {engine:<6} | {f:>8.1} | {b:>8.1} | {:>8.1} | {cf:>8.1} | {cb:>8.1} |",
                g.len(),
                format!("{w}x{h}"),
                f + b,
            );
        }
    }
}
