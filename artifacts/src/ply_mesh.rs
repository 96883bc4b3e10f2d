//! PLY triangle meshes and point clouds (ground-truth scans, LiDAR, our
//! `mesh.ply`). Not the INRIA Gaussian `.ply`, which is `crate::ply`.
//!
//! Reading goes through the `ply-rs-bw` crate, so ASCII and both binary
//! encodings, any scalar types and extra elements (such as the Stanford
//! scans' `range_grid`) are handled; we keep `x y z`, optional
//! `red green blue` (integer types are scaled from their range to `[0, 1]`)
//! and `vertex_indices` / `vertex_index` of a `face` element (polygons are
//! fan-triangulated). Writing is a small binary little-endian writer of our
//! one layout family (positions; optional normals, colours and faces), so a
//! multi-million-vertex mesh does not go through a per-vertex property map;
//! the mesh stage and the synthetic city's GT files both use it.

use std::fs::File;
use std::io::{BufReader, BufWriter, Write};
use std::path::Path;

use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{Property, PropertyAccess, PropertyAccessResult};
use urbangs_engine::image::quantise;
use urbangs_engine::mesh::TriangleMesh;

#[derive(Debug, thiserror::Error)]
pub enum PlyMeshError {
    #[error("{path}: {msg}")]
    Invalid { path: String, msg: String },
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

/// What a PLY file held, with positions in `f64` (LiDAR coordinates can be
/// large before their transform is applied).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PlyGeometry {
    pub positions: Vec<[f64; 3]>,
    /// Empty, or one colour per vertex in `[0, 1]`.
    pub colors: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
}

impl PlyGeometry {
    pub fn into_mesh(self) -> TriangleMesh {
        TriangleMesh {
            positions: self.positions.iter().map(|p| p.map(|v| v as f32)).collect(),
            colors: self.colors,
            triangles: self.triangles,
        }
    }
}

/// One vertex row; unknown properties are ignored.
#[derive(Default)]
struct VertexRow {
    xyz: [Option<f64>; 3],
    rgb: [Option<f32>; 3],
}

fn scalar(p: &Property) -> Option<(f64, f64)> {
    // (value, full-scale value for colours)
    Some(match *p {
        Property::Char(v) => (v as f64, i8::MAX as f64),
        Property::UChar(v) => (v as f64, u8::MAX as f64),
        Property::Short(v) => (v as f64, i16::MAX as f64),
        Property::UShort(v) => (v as f64, u16::MAX as f64),
        Property::Int(v) => (v as f64, i32::MAX as f64),
        Property::UInt(v) => (v as f64, u32::MAX as f64),
        Property::Float(v) => (v as f64, 1.0),
        Property::Double(v) => (v, 1.0),
        _ => return None,
    })
}

impl PropertyAccess for VertexRow {
    fn new() -> Self {
        VertexRow::default()
    }
    fn set_property(&mut self, key: &str, p: Property) -> PropertyAccessResult {
        let Some((v, full)) = scalar(&p) else {
            return PropertyAccessResult::Ignored;
        };
        match key {
            "x" => self.xyz[0] = Some(v),
            "y" => self.xyz[1] = Some(v),
            "z" => self.xyz[2] = Some(v),
            "red" | "r" => self.rgb[0] = Some((v / full) as f32),
            "green" | "g" => self.rgb[1] = Some((v / full) as f32),
            "blue" | "b" => self.rgb[2] = Some((v / full) as f32),
            _ => return PropertyAccessResult::Ignored,
        }
        PropertyAccessResult::Set
    }
}

/// One face row: its vertex index list (any integer type).
#[derive(Default)]
struct FaceRow {
    indices: Option<Vec<i64>>,
}

impl PropertyAccess for FaceRow {
    fn new() -> Self {
        FaceRow::default()
    }
    fn set_property(&mut self, key: &str, p: Property) -> PropertyAccessResult {
        if key != "vertex_indices" && key != "vertex_index" {
            return PropertyAccessResult::Ignored;
        }
        let list: Vec<i64> = match p {
            Property::ListChar(v) => v.into_iter().map(i64::from).collect(),
            Property::ListUChar(v) => v.into_iter().map(i64::from).collect(),
            Property::ListShort(v) => v.into_iter().map(i64::from).collect(),
            Property::ListUShort(v) => v.into_iter().map(i64::from).collect(),
            Property::ListInt(v) => v.into_iter().map(i64::from).collect(),
            Property::ListUInt(v) => v.into_iter().map(i64::from).collect(),
            _ => return PropertyAccessResult::UnsupportedType,
        };
        self.indices = Some(list);
        PropertyAccessResult::Set
    }
}

/// Rows of elements we do not use (read past, stored as nothing).
struct Skip;

impl PropertyAccess for Skip {
    fn new() -> Self {
        Skip
    }
}

/// Reads vertices (and faces, if any) of a PLY file.
pub fn read_ply_geometry(path: &Path) -> Result<PlyGeometry, PlyMeshError> {
    let p = path.display().to_string();
    let invalid = |msg: String| PlyMeshError::Invalid {
        path: p.clone(),
        msg,
    };
    let file = File::open(path).map_err(|source| PlyMeshError::Io {
        path: p.clone(),
        source,
    })?;
    let mut reader = Reader::new(BufReader::new(file));
    let header = Parser::<Skip>::new()
        .read_header(&mut reader)
        .map_err(|e| invalid(format!("not a readable PLY header: {e}")))?;
    let mut out = PlyGeometry::default();
    let mut saw_vertex = false;
    for (_, el) in &header.elements {
        let what = |e: ply_rs_bw::parser::ParseError| {
            invalid(format!(
                "reading element `{}` ({} rows): {e}",
                el.name, el.count
            ))
        };
        match el.name.as_str() {
            "vertex" => {
                saw_vertex = true;
                for name in ["x", "y", "z"] {
                    if !el.properties.contains_key(name) {
                        return Err(invalid(format!(
                            "element `vertex` has no property `{name}`"
                        )));
                    }
                }
                let rows = Parser::<VertexRow>::new()
                    .read_payload_for_element(&mut reader, el, &header)
                    .map_err(what)?;
                let has_rgb = ["red", "green", "blue"]
                    .iter()
                    .all(|n| el.properties.contains_key(*n));
                for (i, r) in rows.into_iter().enumerate() {
                    let [Some(x), Some(y), Some(z)] = r.xyz else {
                        return Err(invalid(format!("vertex {i} lacks a coordinate")));
                    };
                    if !(x.is_finite() && y.is_finite() && z.is_finite()) {
                        return Err(invalid(format!("vertex {i} has a non-finite coordinate")));
                    }
                    out.positions.push([x, y, z]);
                    if has_rgb {
                        out.colors.push(r.rgb.map(|c| c.unwrap_or(0.0)));
                    }
                }
            }
            "face" => {
                let rows = Parser::<FaceRow>::new()
                    .read_payload_for_element(&mut reader, el, &header)
                    .map_err(what)?;
                for (f, r) in rows.into_iter().enumerate() {
                    let idx = r
                        .indices
                        .ok_or_else(|| invalid(format!("face {f} has no `vertex_indices` list")))?;
                    if idx.len() < 3 {
                        return Err(invalid(format!(
                            "face {f} has {} vertices; a face needs 3",
                            idx.len()
                        )));
                    }
                    let mut tri = Vec::with_capacity(idx.len());
                    for &v in &idx {
                        // Vertices may come after faces in the file, so the
                        // range check waits until everything is read.
                        tri.push(
                            u32::try_from(v)
                                .map_err(|_| invalid(format!("face {f} refers to vertex {v}")))?,
                        );
                    }
                    for k in 1..tri.len() - 1 {
                        out.triangles.push([tri[0], tri[k], tri[k + 1]]);
                    }
                }
            }
            _ => {
                Parser::<Skip>::new()
                    .read_payload_for_element(&mut reader, el, &header)
                    .map_err(what)?;
            }
        }
    }
    if !saw_vertex {
        return Err(invalid("the file has no `vertex` element".into()));
    }
    let n = out.positions.len();
    if let Some((f, t)) = out
        .triangles
        .iter()
        .enumerate()
        .find(|(_, t)| t.iter().any(|&v| v as usize >= n))
    {
        return Err(invalid(format!(
            "triangle {f} refers to vertex {} but there are only {n} vertices",
            t.iter().max().expect("3 indices")
        )));
    }
    Ok(out)
}

/// Only the vertex positions (a point cloud).
pub fn read_ply_points(path: &Path) -> Result<Vec<[f64; 3]>, PlyMeshError> {
    Ok(read_ply_geometry(path)?.positions)
}

pub fn read_ply_mesh(path: &Path) -> Result<TriangleMesh, PlyMeshError> {
    Ok(read_ply_geometry(path)?.into_mesh())
}

/// What [`write_ply`] writes: per vertex `x y z` and, when given,
/// `nx ny nz` (floats) and `red green blue` (uchars); and, when given, a
/// face element of `uchar int` vertex lists. What is not given is left out
/// of the header.
pub struct PlyContents<'a> {
    pub comment: &'a str,
    pub positions: &'a [[f32; 3]],
    pub normals: Option<&'a [[f32; 3]]>,
    pub colors: Option<&'a [[u8; 3]]>,
    pub triangles: Option<&'a [[u32; 3]]>,
}

/// Writes a binary little-endian PLY of our one layout family.
pub fn write_ply(path: &Path, ply: &PlyContents) -> Result<(), PlyMeshError> {
    let io = |source| PlyMeshError::Io {
        path: path.display().to_string(),
        source,
    };
    let n = ply.positions.len();
    assert!(
        ply.normals.is_none_or(|v| v.len() == n) && ply.colors.is_none_or(|v| v.len() == n),
        "one normal and one colour per vertex"
    );
    let mut header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment {}\nelement vertex {n}\n\
         property float x\nproperty float y\nproperty float z\n",
        ply.comment
    );
    if ply.normals.is_some() {
        header.push_str("property float nx\nproperty float ny\nproperty float nz\n");
    }
    if ply.colors.is_some() {
        header.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    if let Some(t) = ply.triangles {
        header.push_str(&format!(
            "element face {}\nproperty list uchar int vertex_indices\n",
            t.len()
        ));
    }
    header.push_str("end_header\n");
    let mut w = BufWriter::new(File::create(path).map_err(io)?);
    w.write_all(header.as_bytes()).map_err(io)?;
    for (i, p) in ply.positions.iter().enumerate() {
        let normal = ply.normals.map(|v| &v[i]);
        for v in p.iter().chain(normal.into_iter().flatten()) {
            w.write_all(&v.to_le_bytes()).map_err(io)?;
        }
        if let Some(c) = ply.colors {
            w.write_all(&c[i]).map_err(io)?;
        }
    }
    for t in ply.triangles.unwrap_or_default() {
        w.write_all(&[3u8]).map_err(io)?;
        for &v in t {
            w.write_all(&(v as i32).to_le_bytes()).map_err(io)?;
        }
    }
    w.flush().map_err(io)
}

/// Writes a mesh as `x y z nx ny nz [red green blue]` vertices (the normals
/// from its faces) and its triangles.
pub fn write_ply_mesh(path: &Path, mesh: &TriangleMesh) -> Result<(), PlyMeshError> {
    let with_colors = !mesh.colors.is_empty();
    assert!(
        !with_colors || mesh.colors.len() == mesh.positions.len(),
        "one colour per vertex"
    );
    let normals = mesh.vertex_normals();
    let colors: Vec<[u8; 3]> = mesh.colors.iter().map(|c| c.map(quantise)).collect();
    write_ply(
        path,
        &PlyContents {
            comment: "written by urbangs",
            positions: &mesh.positions,
            normals: Some(&normals),
            colors: with_colors.then_some(colors.as_slice()),
            triangles: Some(&mesh.triangles),
        },
    )
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A coloured tetrahedron, the mesh fixture of this crate's export tests.
    pub(crate) fn tetra() -> TriangleMesh {
        TriangleMesh {
            positions: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
            ],
            colors: vec![
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
                [0.2, 0.4, 0.6],
            ],
            triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        }
    }

    #[test]
    fn binary_mesh_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.ply");
        let m = tetra();
        write_ply_mesh(&path, &m).unwrap();
        let back = read_ply_mesh(&path).unwrap();
        assert_eq!(back.positions, m.positions);
        assert_eq!(back.triangles, m.triangles);
        for (a, b) in back.colors.iter().zip(&m.colors) {
            for k in 0..3 {
                assert!((a[k] - b[k]).abs() <= 0.5 / 255.0 + 1e-6);
            }
        }
    }

    #[test]
    fn ascii_with_quads_and_extra_elements() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("q.ply");
        std::fs::write(
            &path,
            "ply\nformat ascii 1.0\nobj_info scanner\nelement vertex 4\nproperty float x\nproperty float y\n\
             property float z\nproperty float confidence\nelement face 1\nproperty list uchar int vertex_indices\n\
             element range_grid 3\nproperty list uchar int vertex_indices\nend_header\n\
             0 0 0 1\n1 0 0 1\n1 1 0 1\n0 1 0 1\n4 0 1 2 3\n0\n1 2\n0\n",
        )
        .unwrap();
        let g = read_ply_geometry(&path).unwrap();
        assert_eq!(g.positions.len(), 4);
        assert!(g.colors.is_empty());
        assert_eq!(g.triangles, vec![[0, 1, 2], [0, 2, 3]]);
    }

    #[test]
    fn bad_files_name_the_problem() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.ply");
        std::fs::write(
            &path,
            "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n\
             element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n3 0 1 7\n",
        )
        .unwrap();
        let e = read_ply_geometry(&path).unwrap_err().to_string();
        assert!(e.contains("vertex 7") && e.contains("bad.ply"), "{e}");
        std::fs::write(&path, "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n").unwrap();
        let e = read_ply_geometry(&path).unwrap_err().to_string();
        assert!(e.contains("vertex"), "{e}");
        assert!(read_ply_geometry(&dir.path().join("missing.ply")).is_err());
    }
}
