//! Triangle meshes and how we get them from a trained model: TSDF fusion of
//! rendered depth maps into a sparse voxel-block hash ([`tsdf`]), marching
//! cubes at the zero level ([`marching_cubes`]), clean-up ([`postprocess`]),
//! and even surface sampling for evaluation ([`sample`]).

pub mod fusion;
pub mod marching_cubes;
pub mod postprocess;
pub mod preview;
pub mod sample;
pub mod tsdf;

use glam::DVec3;

/// An indexed triangle mesh with optional per-vertex colours (linear RGB in
/// `[0, 1]`). Positions are `f32` like every exchange format we write
/// (glTF, PLY); geometric sums are done in `f64`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriangleMesh {
    pub positions: Vec<[f32; 3]>,
    /// Empty, or one colour per vertex.
    pub colors: Vec<[f32; 3]>,
    /// Counter-clockwise seen from outside (normals point outwards).
    pub triangles: Vec<[u32; 3]>,
}

impl TriangleMesh {
    pub fn vertex(&self, i: u32) -> DVec3 {
        let p = self.positions[i as usize];
        DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64)
    }

    /// The three corners of triangle `t`.
    pub fn corners(&self, t: usize) -> [DVec3; 3] {
        let [a, b, c] = self.triangles[t];
        [self.vertex(a), self.vertex(b), self.vertex(c)]
    }

    /// Area-weighted (unnormalised) normal of triangle `t`: `(b−a)×(c−a)`,
    /// whose length is twice the area.
    pub fn triangle_cross(&self, t: usize) -> DVec3 {
        let [a, b, c] = self.corners(t);
        (b - a).cross(c - a)
    }

    pub fn triangle_area(&self, t: usize) -> f64 {
        0.5 * self.triangle_cross(t).length()
    }

    pub fn area(&self) -> f64 {
        (0..self.triangles.len())
            .map(|t| self.triangle_area(t))
            .sum()
    }

    /// Signed enclosed volume (divergence theorem); positive for a closed
    /// mesh with outward-facing triangles.
    pub fn signed_volume(&self) -> f64 {
        (0..self.triangles.len())
            .map(|t| {
                let [a, b, c] = self.corners(t);
                a.dot(b.cross(c)) / 6.0
            })
            .sum()
    }

    /// Unit vertex normals: the area-weighted mean of incident triangle
    /// normals (isolated vertices get `+z` so the output stays finite).
    pub fn vertex_normals(&self) -> Vec<[f32; 3]> {
        let mut acc = vec![DVec3::ZERO; self.positions.len()];
        for (t, tri) in self.triangles.iter().enumerate() {
            let n = self.triangle_cross(t);
            for &v in tri {
                acc[v as usize] += n;
            }
        }
        acc.into_iter()
            .map(|n| {
                let n = n.try_normalize().unwrap_or(DVec3::Z);
                [n.x as f32, n.y as f32, n.z as f32]
            })
            .collect()
    }

    /// Number of undirected edges not used by exactly two triangles, and
    /// whether every shared edge is traversed in opposite directions by its
    /// two triangles. `(0, true)` means closed and consistently oriented.
    pub fn edge_manifold_report(&self) -> (usize, bool) {
        use std::collections::HashMap;
        let mut edges: HashMap<(u32, u32), (u32, i32)> = HashMap::new();
        for tri in &self.triangles {
            for k in 0..3 {
                let (a, b) = (tri[k], tri[(k + 1) % 3]);
                let key = (a.min(b), a.max(b));
                let e = edges.entry(key).or_insert((0, 0));
                e.0 += 1;
                e.1 += if a < b { 1 } else { -1 };
            }
        }
        let bad = edges.values().filter(|(n, _)| *n != 2).count();
        let oriented = edges.values().all(|&(n, s)| n != 2 || s == 0);
        (bad, oriented)
    }

    /// Axis-aligned bounds, `None` for a mesh without vertices.
    pub fn bounds(&self) -> Option<(DVec3, DVec3)> {
        let mut it = self.positions.iter();
        let first = it.next()?;
        let p0 = DVec3::new(first[0] as f64, first[1] as f64, first[2] as f64);
        Some(it.fold((p0, p0), |(lo, hi), p| {
            let p = DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            (lo.min(p), hi.max(p))
        }))
    }
}
