//! The exact ray caster: one ray through each pixel centre gives the
//! ground-truth z-depth and camera-frame normal; `n × n` stratified rays
//! per pixel give the (anti-aliased) colour.

use glam::{DMat3, DVec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::primitives::Ray;
use super::scene::Scene;
use crate::camera::{Camera, Intrinsics};
use crate::image::ImageF32;

/// Image size, field of view and anti-aliasing of the rendered views.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RenderParams {
    pub width: u32,
    pub height: u32,
    /// Horizontal field of view, degrees.
    pub fov_x_deg: f64,
    /// Colour samples per pixel along each axis (`n²` per pixel).
    pub samples_per_axis: u32,
}

impl RenderParams {
    /// The PINHOLE intrinsics every view shares (square pixels, centred
    /// principal point).
    pub fn intrinsics(&self) -> Intrinsics {
        let f = 0.5 * self.width as f64 / (0.5 * self.fov_x_deg.to_radians()).tan();
        Intrinsics {
            width: self.width,
            height: self.height,
            fx: f,
            fy: f,
            cx: 0.5 * self.width as f64,
            cy: 0.5 * self.height as f64,
        }
    }
}

/// One rendered view.
pub struct ViewRender {
    /// RGB in `[0, 1]`.
    pub rgb: ImageF32,
    /// `H × W` z-depth in metres; 0 where the pixel sees the sky.
    pub depth: Vec<f32>,
    /// `H × W × 3` unit normals in the camera frame pointing towards the
    /// camera; `(0, 0, 0)` where the pixel sees the sky.
    pub normal: Vec<f32>,
}

struct PixelRays {
    origin: DVec3,
    /// Camera-to-world rotation.
    r_cw: DMat3,
    r_wc: DMat3,
}

impl PixelRays {
    /// World ray through pixel position `(u, v)` whose camera-frame
    /// direction has z = 1, so the hit parameter `t` is the z-depth.
    fn ray(&self, cam: &Camera, u: f64, v: f64) -> Ray {
        Ray {
            origin: self.origin,
            dir: self.r_cw * cam.ray_camera(u, v),
        }
    }
}

pub fn render(scene: &Scene, cam: &Camera, samples_per_axis: u32) -> ViewRender {
    let (w, h) = (
        cam.intrinsics.width as usize,
        cam.intrinsics.height as usize,
    );
    let r_wc = cam.pose.rotation();
    let rays = PixelRays {
        origin: cam.pose.center(),
        r_cw: r_wc.transpose(),
        r_wc,
    };
    let n = samples_per_axis.max(1) as usize;
    let mut rgb = vec![0f32; w * h * 3];
    let mut depth = vec![0f32; w * h];
    let mut normal = vec![0f32; w * h * 3];
    rgb.par_chunks_mut(w * 3)
        .zip(depth.par_chunks_mut(w))
        .zip(normal.par_chunks_mut(w * 3))
        .enumerate()
        .for_each(|(y, ((rgb_row, depth_row), normal_row))| {
            for x in 0..w {
                let centre = rays.ray(cam, x as f64 + 0.5, y as f64 + 0.5);
                if let Some(hit) = scene.intersect(&centre, 0.0, f64::INFINITY) {
                    depth_row[x] = hit.t as f32;
                    let mut nc = rays.r_wc * hit.normal;
                    // Towards the camera: against the viewing ray.
                    if nc.dot(cam.ray_camera(x as f64 + 0.5, y as f64 + 0.5)) > 0.0 {
                        nc = -nc;
                    }
                    normal_row[3 * x..3 * x + 3].copy_from_slice(&nc.as_vec3().to_array());
                }
                let mut c = DVec3::ZERO;
                for sy in 0..n {
                    for sx in 0..n {
                        let u = x as f64 + (sx as f64 + 0.5) / n as f64;
                        let v = y as f64 + (sy as f64 + 0.5) / n as f64;
                        let ray = rays.ray(cam, u, v);
                        c += match scene.intersect(&ray, 0.0, f64::INFINITY) {
                            Some(hit) => scene.radiance(&hit, ray.dir),
                            None => scene.lighting.sky(ray.dir.normalize()),
                        };
                    }
                }
                c /= (n * n) as f64;
                rgb_row[3 * x..3 * x + 3].copy_from_slice(&c.as_vec3().to_array());
            }
        });
    ViewRender {
        rgb: ImageF32::from_vec(w, h, 3, rgb),
        depth,
        normal,
    }
}
