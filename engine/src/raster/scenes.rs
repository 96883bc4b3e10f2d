//! Random test scenes and cameras shared by the CPU engine's tests and the
//! GPU engines' parity tests (so every engine is checked on the same
//! scenes): anisotropic, rotated, mutually occluding Gaussians; and the
//! raster benchmarks' workloads, shared by every engine's benchmark.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::camera::{Camera, Intrinsics, Pose};
use crate::gaussians::{Gaussians, logit, sh_coeffs};

/// A camera at the origin looking down +z, slightly off-centre principal point.
pub fn camera(width: u32, height: u32, f: f64) -> Camera {
    Camera {
        intrinsics: Intrinsics {
            width,
            height,
            fx: f,
            fy: f * 1.05,
            cx: width as f64 * 0.5 + 0.7,
            cy: height as f64 * 0.5 - 0.4,
        },
        pose: Pose::identity(),
    }
}

/// A camera looking at the origin from `(0.3, -0.2, -3)`, slightly rotated.
pub fn tilted_camera(width: u32, height: u32, f: f64) -> Camera {
    let r = glam::DMat3::from_euler(glam::EulerRot::XYZ, 0.05, -0.08, 0.03);
    let c = glam::DVec3::new(0.3, -0.2, -3.0);
    Camera {
        pose: Pose::from_rotation_translation(r, -(r * c)),
        ..camera(width, height, f)
    }
}

/// Random quaternion (not unit length on purpose: the renderer normalises).
fn random_quat(rng: &mut ChaCha8Rng) -> [f32; 4] {
    let q: [f32; 4] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
    let n = q.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-3);
    let s = rng.random_range(0.7..1.4) / n;
    q.map(|v| v * s)
}

/// Small random scene around the origin: anisotropic, rotated, mutually
/// occluding Gaussians; `flat` makes one scale much smaller (for depth and
/// normals) and includes a near-grazing one.
pub fn random_scene(seed: u64, n: usize, flat: bool, degree: u32) -> Gaussians {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut g = Gaussians::empty(degree);
    let k = crate::gaussians::sh_coeffs(degree);
    for i in 0..n {
        let mean = [
            rng.random_range(-0.6..0.6),
            rng.random_range(-0.45..0.45),
            rng.random_range(-0.5..0.5),
        ];
        let mut ls = [
            rng.random_range(-2.6..-1.6f32),
            rng.random_range(-2.6..-1.6f32),
            rng.random_range(-2.6..-1.6f32),
        ];
        let mut quat = random_quat(&mut rng);
        if flat {
            ls[i % 3] = -5.0;
            if i == 0 {
                // Plane normal ~80° away from the viewing direction.
                let a = 0.5 * 80f32.to_radians();
                quat = [a.cos(), a.sin(), 0.0, 0.0];
                ls = [-1.8, -1.9, -5.0];
            }
        }
        let op = logit(rng.random_range(0.3..0.9));
        let mut sh = vec![0.0f32; 3 * k];
        for (j, v) in sh.iter_mut().enumerate() {
            *v = if j < 3 {
                rng.random_range(-1.0..1.5)
            } else {
                rng.random_range(-0.3..0.3)
            };
        }
        g.push(mean, ls, quat, op, &sh);
    }
    g
}

/// The benchmarks' pinhole camera at the origin, centred principal point.
pub fn bench_camera(width: u32, height: u32, f: f64) -> Camera {
    Camera {
        intrinsics: Intrinsics {
            width,
            height,
            fx: f,
            fy: f,
            cx: width as f64 / 2.0,
            cy: height as f64 / 2.0,
        },
        pose: Pose::identity(),
    }
}

fn push_random(g: &mut Gaussians, rng: &mut ChaCha8Rng, p: [f32; 3], scale: f32, flat: bool) {
    let k = sh_coeffs(g.sh_degree);
    let q: [f32; 4] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
    let s = scale.ln();
    let mut ls = [0.0f32; 3].map(|_| s + rng.random_range(-0.5..0.5));
    if flat {
        ls[2] = s - 3.0;
    }
    let sh: Vec<f32> = (0..3 * k)
        .map(|j| {
            if j < 3 {
                rng.random_range(-1.0..1.0)
            } else {
                rng.random_range(-0.1..0.1)
            }
        })
        .collect();
    g.push(p, ls, q, logit(rng.random_range(0.1..0.9)), &sh);
}

/// Benchmark workload: `n` Gaussians filling the view frustum between depths 2 and 10, each
/// half as wide as the mean spacing (a volumetric cloud).
pub fn frustum_scene(n: usize, cam: &Camera, seed: u64) -> Gaussians {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let k = &cam.intrinsics;
    let (near, far) = (2.0f64, 10.0f64);
    let (tx, ty) = (k.width as f64 / k.fx, k.height as f64 / k.fy);
    let volume = tx * ty * (far.powi(3) - near.powi(3)) / 3.0;
    let spacing = (volume / n as f64).cbrt() as f32;
    let mut g = Gaussians::empty(3);
    for _ in 0..n {
        let z = rng.random_range(near..far);
        let x = (rng.random_range(-0.5..0.5) * tx * z) as f32;
        let y = (rng.random_range(-0.5..0.5) * ty * z) as f32;
        push_random(&mut g, &mut rng, [x, y, z as f32], 0.5 * spacing, false);
    }
    g
}

/// Benchmark workload: a lund_door-like view: the fixture's camera at quarter resolution
/// (323×483, f = 2435/4) looking at a wall ~6 units away, `n` flat
/// Gaussians on it sized like the INRIA initialisation (σ ≈ the spacing).
pub fn door_scene(n: usize, seed: u64) -> (Gaussians, Camera) {
    let cam = bench_camera(323, 483, 2435.38 / 4.0);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let k = &cam.intrinsics;
    let z0 = 6.0f64;
    let (w, h) = (
        1.2 * k.width as f64 / k.fx * z0,
        1.2 * k.height as f64 / k.fy * z0,
    );
    let spacing = ((w * h) / n as f64).sqrt() as f32;
    let mut g = Gaussians::empty(3);
    for _ in 0..n {
        let x = rng.random_range(-0.5..0.5) * w;
        let y = rng.random_range(-0.5..0.5) * h;
        let z = z0 + 0.3 * x + rng.random_range(-0.2..0.2);
        push_random(
            &mut g,
            &mut rng,
            [x as f32, y as f32, z as f32],
            spacing,
            true,
        );
    }
    (g, cam)
}
