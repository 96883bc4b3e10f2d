//! Preview pictures of a triangle mesh for people (the run report): a
//! z-buffered CPU triangle rasteriser with two-sided Lambert shading of the
//! vertex colours under a head light, and orbit cameras around the mesh.
//! Pixel centres and the camera model are those of [`crate::camera`].

use glam::DVec3;

use super::TriangleMesh;
use crate::camera::{Camera, Intrinsics, Pose};
use crate::image::ImageF32;

/// Shade of a mesh without vertex colours.
const GREY: [f32; 3] = [0.8, 0.8, 0.8];
/// Light that reaches faces seen edge-on, so they do not vanish.
const AMBIENT: f32 = 0.25;

/// Renders `mesh` from `camera` over `background`. Triangles with a corner
/// at or behind the camera plane are skipped (previews look from outside).
pub fn render_mesh(mesh: &TriangleMesh, camera: &Camera, background: [f32; 3]) -> ImageF32 {
    let k = camera.intrinsics;
    let (w, h) = (k.width as usize, k.height as usize);
    let mut img = ImageF32::zeros(w, h, 3);
    for px in img.data.chunks_exact_mut(3) {
        px.copy_from_slice(&background);
    }
    let mut zbuf = vec![f32::INFINITY; w * h];
    let coloured = mesh.colors.len() == mesh.positions.len();
    // Camera-space positions and pixel coordinates of every vertex.
    let cam: Vec<DVec3> = mesh
        .positions
        .iter()
        .map(|p| {
            camera
                .pose
                .world_to_camera(DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64))
        })
        .collect();
    for tri in &mesh.triangles {
        let c = tri.map(|i| cam[i as usize]);
        if c.iter().any(|p| p.z <= 1e-6) {
            continue;
        }
        let n = (c[1] - c[0]).cross(c[2] - c[0]);
        let len = n.length();
        if len == 0.0 {
            continue;
        }
        // Head light: the light travels along the view ray of the centroid.
        let ray = (c[0] + c[1] + c[2]).normalize();
        let shade = AMBIENT + (1.0 - AMBIENT) * (n.dot(ray) / len).abs() as f32;
        let s = c.map(|p| [k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy]);
        let area = edge(s[0], s[1], s[2]);
        if area.abs() < 1e-12 {
            continue;
        }
        let cols = tri.map(|i| {
            if coloured {
                mesh.colors[i as usize]
            } else {
                GREY
            }
        });
        let x0 = s
            .iter()
            .map(|p| p[0])
            .fold(f64::INFINITY, f64::min)
            .floor()
            .max(0.0) as usize;
        let y0 = s
            .iter()
            .map(|p| p[1])
            .fold(f64::INFINITY, f64::min)
            .floor()
            .max(0.0) as usize;
        let x1 = (s
            .iter()
            .map(|p| p[0])
            .fold(f64::NEG_INFINITY, f64::max)
            .ceil() as i64)
            .min(w as i64 - 1);
        let y1 = (s
            .iter()
            .map(|p| p[1])
            .fold(f64::NEG_INFINITY, f64::max)
            .ceil() as i64)
            .min(h as i64 - 1);
        if x1 < 0 || y1 < 0 {
            continue;
        }
        for y in y0..=y1 as usize {
            for x in x0..=x1 as usize {
                let q = [x as f64 + 0.5, y as f64 + 0.5];
                // Barycentrics from signed areas; either winding is drawn.
                let b = [
                    edge(s[1], s[2], q) / area,
                    edge(s[2], s[0], q) / area,
                    edge(s[0], s[1], q) / area,
                ];
                if b.iter().any(|&v| v < 0.0) {
                    continue;
                }
                // 1/z is affine in screen space: perspective-correct depth
                // and colour weights.
                let inv_z: f64 = (0..3).map(|i| b[i] / c[i].z).sum();
                let z = (1.0 / inv_z) as f32;
                let p = y * w + x;
                if z >= zbuf[p] {
                    continue;
                }
                zbuf[p] = z;
                let out = &mut img.data[3 * p..3 * p + 3];
                for (ch, o) in out.iter_mut().enumerate() {
                    let v: f64 = (0..3)
                        .map(|i| b[i] / c[i].z * cols[i][ch] as f64)
                        .sum::<f64>()
                        / inv_z;
                    *o = (v as f32 * shade).clamp(0.0, 1.0);
                }
            }
        }
    }
    img
}

/// Twice the signed area of the triangle `(a, b, q)`.
#[inline]
fn edge(a: [f64; 2], b: [f64; 2], q: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (q[1] - a[1]) - (b[1] - a[1]) * (q[0] - a[0])
}

/// A camera at `eye` looking at `target`, `up` pointing up in the image.
pub fn look_at(eye: DVec3, target: DVec3, up: DVec3, intrinsics: Intrinsics) -> Camera {
    let forward = (target - eye).normalize();
    let mut right = forward.cross(up);
    if right.length_squared() < 1e-12 {
        // Looking along `up`: any perpendicular will do.
        right = forward.any_orthonormal_vector();
    }
    let right = right.normalize();
    let down = forward.cross(right);
    let r = glam::DMat3::from_cols(right, down, forward).transpose();
    Camera {
        intrinsics,
        pose: Pose::from_rotation_translation(r, -(r * eye)),
    }
}

/// `count` cameras on a circle around the mesh, `elevation_deg` above the
/// horizon of `up`, framing the 2nd–98th percentile box of the vertices
/// (stray fragments do not shrink the picture) with a horizontal field of
/// view of 60°.
pub fn orbit_cameras(
    mesh: &TriangleMesh,
    up: DVec3,
    count: usize,
    elevation_deg: f64,
    width: u32,
    height: u32,
) -> Vec<Camera> {
    if mesh.positions.is_empty() || count == 0 {
        return Vec::new();
    }
    let up = up.normalize();
    let mut lo = DVec3::ZERO;
    let mut hi = DVec3::ZERO;
    for axis in 0..3 {
        let mut v: Vec<f32> = mesh.positions.iter().map(|p| p[axis]).collect();
        v.sort_unstable_by(f32::total_cmp);
        lo[axis] = v[v.len() / 50] as f64;
        hi[axis] = v[v.len() * 49 / 50] as f64;
    }
    let centre = 0.5 * (lo + hi);
    let radius = (0.5 * (hi - lo).length()).max(1e-6);
    let half_fov = 30f64.to_radians();
    let fx = 0.5 * width as f64 / half_fov.tan();
    let intrinsics = Intrinsics {
        width,
        height,
        fx,
        fy: fx,
        cx: 0.5 * width as f64,
        cy: 0.5 * height as f64,
    };
    // The sphere around the box fits the narrower field of view.
    let half_narrow = (0.5 * width.min(height) as f64 / fx).atan();
    let dist = radius / half_narrow.sin();
    let e1 = up.any_orthonormal_vector();
    let e2 = up.cross(e1);
    let el = elevation_deg.to_radians();
    (0..count)
        .map(|i| {
            let az = std::f64::consts::TAU * (i as f64 + 0.125) / count as f64;
            let dir = el.cos() * (az.cos() * e1 + az.sin() * e2) + el.sin() * up;
            look_at(centre + dist * dir, centre, up, intrinsics)
        })
        .collect()
}

/// A coarser copy of `mesh` with at most `max_triangles` triangles, by
/// vertex clustering on a grid (each cell's vertices merge into their mean
/// position and colour; collapsed and duplicate triangles go), the cell
/// growing by 1.5× until the budget holds. Crude, but fast and robust:
/// what an interactive preview in a web page needs.
pub fn simplify(mesh: &TriangleMesh, max_triangles: usize) -> TriangleMesh {
    if mesh.triangles.len() <= max_triangles || mesh.positions.is_empty() {
        return mesh.clone();
    }
    let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    for p in &mesh.positions {
        let v = DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        lo = lo.min(v);
        hi = hi.max(v);
    }
    let diag = (hi - lo).length().max(1e-9);
    // A start where a uniform surface would land near the budget.
    let mut cell = diag / (max_triangles as f64).sqrt();
    let coloured = mesh.colors.len() == mesh.positions.len();
    loop {
        let mut index = rustc_hash::FxHashMap::default();
        let mut sums: Vec<(DVec3, [f64; 3], usize)> = Vec::new();
        let remap: Vec<u32> = mesh
            .positions
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let v = DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                let key = ((v - lo) / cell).floor().as_ivec3().to_array();
                let id = *index.entry(key).or_insert_with(|| {
                    sums.push((DVec3::ZERO, [0.0; 3], 0));
                    sums.len() - 1
                });
                let c = if coloured { mesh.colors[i] } else { GREY };
                let s = &mut sums[id];
                s.0 += v;
                for (sum, ch) in s.1.iter_mut().zip(c) {
                    *sum += ch as f64;
                }
                s.2 += 1;
                id as u32
            })
            .collect();
        let mut seen = rustc_hash::FxHashSet::default();
        let triangles: Vec<[u32; 3]> = mesh
            .triangles
            .iter()
            .map(|t| t.map(|i| remap[i as usize]))
            .filter(|t| t[0] != t[1] && t[1] != t[2] && t[0] != t[2])
            .filter(|t| {
                // One copy per vertex set, whatever its rotation.
                let mut k = *t;
                k.sort_unstable();
                seen.insert(k)
            })
            .collect();
        if triangles.len() <= max_triangles {
            let n = |s: &(DVec3, [f64; 3], usize)| s.2 as f64;
            return TriangleMesh {
                positions: sums
                    .iter()
                    .map(|s| (s.0 / n(s)).as_vec3().to_array())
                    .collect(),
                colors: sums
                    .iter()
                    .map(|s| s.1.map(|c| (c / n(s)) as f32))
                    .collect(),
                triangles,
            };
        }
        cell *= 1.5;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quad(z: f32, colour: [f32; 3]) -> TriangleMesh {
        TriangleMesh {
            positions: vec![
                [-1.0, -1.0, z],
                [1.0, -1.0, z],
                [1.0, 1.0, z],
                [-1.0, 1.0, z],
            ],
            colors: vec![colour; 4],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
        }
    }

    fn camera() -> Camera {
        let k = Intrinsics {
            width: 32,
            height: 32,
            fx: 32.0,
            fy: 32.0,
            cx: 16.0,
            cy: 16.0,
        };
        look_at(DVec3::new(0.0, 0.0, 5.0), DVec3::ZERO, DVec3::Y, k)
    }

    #[test]
    fn a_facing_quad_covers_its_projection_at_full_light() {
        let img = render_mesh(&quad(0.0, [1.0, 0.5, 0.0]), &camera(), [0.0; 3]);
        // The quad spans ±1 at distance 5: ±6.4 px around the centre, so the
        // pixel centres 10.5..=21.5 on each axis, 12 × 12 of them.
        let covered = img.data.chunks_exact(3).filter(|p| p[0] > 0.0).count();
        assert_eq!(covered, 144);
        let c = img.pixel(16, 16);
        // Nearly full light (the head light is not exactly along this
        // pixel's ray), hue unchanged.
        assert!(
            c[0] > 0.99 && c[0] <= 1.0 && (c[1] / c[0] - 0.5).abs() < 1e-4,
            "{c:?}"
        );
        assert_eq!(img.pixel(0, 0), &[0.0, 0.0, 0.0]);
    }

    #[test]
    fn the_nearer_surface_wins() {
        let mut m = quad(0.0, [1.0, 0.0, 0.0]);
        let front = quad(1.0, [0.0, 1.0, 0.0]);
        let base = m.positions.len() as u32;
        m.positions.extend(front.positions);
        m.colors.extend(front.colors);
        m.triangles
            .extend(front.triangles.iter().map(|t| t.map(|i| i + base)));
        let img = render_mesh(&m, &camera(), [0.0; 3]);
        let c = img.pixel(16, 16);
        assert!(
            c[1] > 0.9 && c[0] == 0.0,
            "the z = 1 quad is in front: {c:?}"
        );
    }

    #[test]
    fn simplify_meets_the_budget_and_keeps_the_extent() {
        // A 40×40 grid of quads in the plane z = 0: 3200 triangles.
        let n = 41;
        let mut m = TriangleMesh::default();
        for y in 0..n {
            for x in 0..n {
                m.positions.push([x as f32, y as f32, 0.0]);
                m.colors.push([0.5, 0.25, 1.0]);
            }
        }
        for y in 0..n - 1 {
            for x in 0..n - 1 {
                let i = (y * n + x) as u32;
                let n = n as u32;
                m.triangles.push([i, i + 1, i + n + 1]);
                m.triangles.push([i, i + n + 1, i + n]);
            }
        }
        let s = simplify(&m, 500);
        assert!(
            s.triangles.len() <= 500 && s.triangles.len() > 100,
            "{}",
            s.triangles.len()
        );
        assert_eq!(s.colors.len(), s.positions.len());
        assert!((s.colors[0][1] - 0.25).abs() < 1e-6);
        let max_x = s.positions.iter().map(|p| p[0]).fold(0.0f32, f32::max);
        assert!(max_x > 35.0, "the extent survives: {max_x}");
        assert_eq!(simplify(&m, 10_000), m, "under budget: unchanged");
    }

    #[test]
    fn orbit_cameras_look_at_the_mesh() {
        let m = quad(0.0, [1.0; 3]);
        let cams = orbit_cameras(&m, DVec3::Z, 4, 45.0, 64, 48);
        assert_eq!(cams.len(), 4);
        for c in &cams {
            let (px, z) = c.project(DVec3::ZERO).expect("centre in front");
            assert!((px[0] - 32.0).abs() < 1e-6 && (px[1] - 24.0).abs() < 1e-6 && z > 0.0);
            let img = render_mesh(&m, c, [0.0; 3]);
            assert!(img.data.iter().any(|&v| v > 0.0));
        }
    }
}
