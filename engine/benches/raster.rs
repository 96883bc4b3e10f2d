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
use urbangs_engine::bench::{Workload, random_output_grads, time_forward_backward, workloads};
use urbangs_engine::raster::{CpuRasterizer, Rasterizer, RenderOptions};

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

fn run(work: &Workload, reps: usize) {
    let (g, cam) = (&work.gaussians, &work.camera);
    let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
    let grads = random_output_grads(cam, 1);
    // The peak heap of one forward + backward (the timing loop's warm-up
    // pass comes after, so it is not counted twice).
    let base = CURRENT.load(Ordering::Relaxed);
    PEAK.store(base, Ordering::Relaxed);
    let opts = RenderOptions::default();
    let (out, ctx) = CpuRasterizer.forward(g, cam, &opts).unwrap();
    let gg = CpuRasterizer.backward(g, &ctx, &grads).unwrap();
    let peak_mb = (PEAK.load(Ordering::Relaxed) - base) as f64 / 1e6;
    let pairs = ctx.pixel_pairs();
    let intersections = ctx.intersections();
    drop((out, ctx, gg));
    let t = time_forward_backward(&CpuRasterizer, work, &grads, reps, &opts).unwrap();
    let (f, b) = (t.forward_ms, t.backward_ms);
    let (cf, cb) = (t.forward_cpu_ms, t.backward_cpu_ms);
    println!(
        "| {:<20} | {:>9} | {:>9} | {:>10} | {f:>8.1} | {b:>8.1} | {:>8.1} | {cf:>8.1} | {cb:>8.1} | {:>7.0} | {peak_mb:>8.1} |",
        work.name,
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
    for work in workloads(filter.as_deref()) {
        run(&work, reps);
    }
}
