//! Benchmark support: process CPU time for every benchmark, and what every
//! engine's raster benchmark shares so the engines are timed on the same
//! workloads the same way (`cargo bench -p urbangs-engine --bench raster`,
//! `cargo bench -p urbangs-wgpu --bench raster`): the workload list, the
//! random upstream gradients, and the timing loop (medians of wall-clock
//! and process CPU time per forward and backward pass).

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::camera::Camera;
use crate::gaussians::Gaussians;
use crate::image::ImageF32;
use crate::raster::scenes::{bench_camera, door_scene, frustum_scene};
use crate::raster::{OutputGrads, RasterError, Rasterizer, RenderOptions};

/// One benchmark workload.
pub struct Workload {
    pub name: String,
    pub gaussians: Gaussians,
    pub camera: Camera,
    /// Repetitions are capped here (the million-Gaussian workloads are slow).
    pub max_reps: usize,
}

/// The raster benchmark's workloads whose name contains `filter` (all
/// without one): lund_door-like views with 11k and 40k Gaussians, and
/// frustum-filling clouds from 100k to 1M Gaussians at two resolutions.
pub fn workloads(filter: Option<&str>) -> Vec<Workload> {
    let want = |n: &str| filter.is_none_or(|f| n.contains(f));
    let mut out = Vec::new();
    for (n, name) in [
        (11_384, "lund_door-like 11k"),
        (40_000, "lund_door-like 40k"),
    ] {
        if want(name) {
            let (gaussians, camera) = door_scene(n, 3);
            out.push(Workload {
                name: name.to_string(),
                gaussians,
                camera,
                max_reps: usize::MAX,
            });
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
            let camera = bench_camera(w, h, w as f64 * 0.8);
            out.push(Workload {
                name,
                gaussians: frustum_scene(n, &camera, 7),
                camera,
                max_reps: if n >= 1_000_000 { 3 } else { usize::MAX },
            });
        }
    }
    out
}

/// Uniform random upstream gradients in `[-1, 1)` for every output of a
/// render from `camera`.
pub fn random_output_grads(camera: &Camera, seed: u64) -> OutputGrads {
    let (w, h) = (
        camera.intrinsics.width as usize,
        camera.intrinsics.height as usize,
    );
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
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
    OutputGrads {
        rgb: Some(img(3)),
        alpha: Some(img(1)),
        depth: Some(img(1)),
        normal: Some(img(3)),
    }
}

/// Medians over the timed repetitions, milliseconds.
#[derive(Clone, Copy, Debug)]
pub struct Timing {
    pub forward_ms: f64,
    pub backward_ms: f64,
    /// Process CPU time (all threads): on a shared machine wall-clock
    /// times mostly measure the neighbours.
    pub forward_cpu_ms: f64,
    pub backward_cpu_ms: f64,
}

/// CPU time of the whole process (all threads), seconds.
pub fn cpu_seconds() -> f64 {
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: getrusage only writes into the struct we own.
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 * 1e-6;
    t(u.ru_utime) + t(u.ru_stime)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Times `reps` forward + backward passes of `r` on `work` (after one
/// untimed warm-up pass) with render options `opts`.
pub fn time_forward_backward<R: Rasterizer>(
    r: &R,
    work: &Workload,
    grads: &OutputGrads,
    reps: usize,
    opts: &RenderOptions,
) -> Result<Timing, RasterError> {
    let (g, cam) = (&work.gaussians, &work.camera);
    let (_, ctx) = r.forward(g, cam, opts)?;
    r.backward(g, &ctx, grads)?;
    let reps = reps.clamp(1, work.max_reps);
    let (mut tf, mut tb, mut cf, mut cb) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for _ in 0..reps {
        let (c0, t0) = (cpu_seconds(), Instant::now());
        let (out, ctx) = r.forward(g, cam, opts)?;
        let (c1, t1) = (cpu_seconds(), Instant::now());
        let gg = r.backward(g, &ctx, grads)?;
        let (c2, t2) = (cpu_seconds(), Instant::now());
        std::hint::black_box((&out, &gg));
        tf.push((t1 - t0).as_secs_f64() * 1e3);
        tb.push((t2 - t1).as_secs_f64() * 1e3);
        cf.push((c1 - c0) * 1e3);
        cb.push((c2 - c1) * 1e3);
    }
    Ok(Timing {
        forward_ms: median(tf),
        backward_ms: median(tb),
        forward_cpu_ms: median(cf),
        backward_cpu_ms: median(cb),
    })
}
