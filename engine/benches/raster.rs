//! Rasteriser benchmark: `cargo bench -p urbangs-engine --bench raster`.
//!
//! Prints, per synthetic workload, the median forward and backward
//! wall-clock times, the same in process CPU time (all threads; on a
//! loaded machine the honest figure — divide by the thread count for an
//! idle machine's wall time), Gaussian–pixel pairs per CPU second (pairs
//! inside culling rectangles, forward + backward) and the peak heap memory
//! of one forward + backward (measured with a counting allocator). `--quick` runs fewer
//! repetitions; a name filter as first free argument picks workloads.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use urbangs_engine::camera::Camera;
use urbangs_engine::gaussians::Gaussians;
use urbangs_engine::image::ImageF32;
use urbangs_engine::raster::scenes::{bench_camera as camera, door_scene, frustum_scene};
use urbangs_engine::raster::{CpuRasterizer, OutputGrads, Rasterizer, RenderOptions};

struct Counting;
static CURRENT: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(l) };
        if !p.is_null() {
            let now = CURRENT.fetch_add(l.size(), Ordering::Relaxed) + l.size();
            PEAK.fetch_max(now, Ordering::Relaxed);
        }
        p
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) };
        CURRENT.fetch_sub(l.size(), Ordering::Relaxed);
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// CPU time of the whole process (all threads), seconds: wall-clock times
/// on a shared machine mostly measure the neighbours.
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

fn run(name: &str, g: &Gaussians, cam: &Camera, reps: usize) {
    let r = CpuRasterizer;
    let opts = RenderOptions::default();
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
    // Warm-up, and the peak heap of one forward + backward.
    let base = CURRENT.load(Ordering::Relaxed);
    PEAK.store(base, Ordering::Relaxed);
    let (out, ctx) = r.forward(g, cam, &opts).unwrap();
    let gg = r.backward(g, &ctx, &grads).unwrap();
    let peak_mb = (PEAK.load(Ordering::Relaxed) - base) as f64 / 1e6;
    let pairs = ctx.pixel_pairs();
    let intersections = ctx.intersections();
    drop((out, ctx, gg));
    let (mut tf, mut tb, mut cf, mut cb) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for _ in 0..reps {
        let (c0, t0) = (cpu_seconds(), Instant::now());
        let (out, ctx) = r.forward(g, cam, &opts).unwrap();
        let (c1, t1) = (cpu_seconds(), Instant::now());
        let gg = r.backward(g, &ctx, &grads).unwrap();
        let (c2, t2) = (cpu_seconds(), Instant::now());
        std::hint::black_box((&out, &gg));
        tf.push((t1 - t0).as_secs_f64() * 1e3);
        tb.push((t2 - t1).as_secs_f64() * 1e3);
        cf.push((c1 - c0) * 1e3);
        cb.push((c2 - c1) * 1e3);
    }
    let (f, b) = (median(tf), median(tb));
    let (cf, cb) = (median(cf), median(cb));
    println!(
        "| {name:<20} | {:>9} | {:>9} | {:>10} | {f:>8.1} | {b:>8.1} | {:>8.1} | {cf:>8.1} | {cb:>8.1} | {:>7.0} | {peak_mb:>8.1} |",
        g.len(),
        format!("{w}x{h}"),
        intersections,
        f + b,
        pairs as f64 / ((cf + cb) * 1e-3) / 1e6,
    );
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let quick = args.iter().any(|a| a == "--quick");
    let filter = args.iter().find(|a| !a.starts_with('-')).cloned();
    let reps = if quick { 3 } else { 7 };
    println!(
        "rayon threads: {}; times are medians of {reps} runs",
        rayon::current_num_threads()
    );
    println!(
        "| workload             | Gaussians | image     | tile pairs | fwd ms   | bwd ms   | total ms | fwd cpu  | bwd cpu  | Mpair/s | peak MB  |"
    );
    println!(
        "|----------------------|-----------|-----------|------------|----------|----------|----------|----------|----------|---------|----------|"
    );
    let want = |n: &str| filter.as_deref().is_none_or(|f| n.contains(f));
    for (n, name) in [
        (11_384, "lund_door-like 11k"),
        (40_000, "lund_door-like 40k"),
    ] {
        if want(name) {
            let (g, cam) = door_scene(n, 3);
            run(name, &g, &cam, reps);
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
            let cam = camera(w, h, w as f64 * 0.8);
            let g = frustum_scene(n, &cam, 7);
            run(
                &name,
                &g,
                &cam,
                if n >= 1_000_000 { reps.min(3) } else { reps },
            );
        }
    }
}
