//! The `mesh` artifact: the extracted surface as `mesh.ply` (binary PLY,
//! see [`crate::ply_mesh`]) and `mesh.glb` (binary glTF 2.0 through the
//! `gltf` crate's JSON types), both with positions, unit vertex normals and
//! vertex colours, plus `mesh.json` with counts, the fusion statistics
//! (`stats`) and the [`FusionRecord`] (`fusion`: the extraction and the
//! views fused, so the metrics stage can rerun it on exact depth).
//!
//! glTF layout: one buffer, one bufferView per attribute, `POSITION`
//! (float VEC3 with min/max), `NORMAL` (float VEC3), `COLOR_0` (normalised
//! unsigned byte VEC4, so every element stays 4-byte aligned as the spec
//! requires) and `u32` indices, in one node of one scene.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::Path;

use gltf::json;
use json::validation::Checked::Valid;
use json::validation::USize64;
use serde::{Deserialize, Serialize};
use urbangs_engine::image::quantise;
use urbangs_engine::mesh::TriangleMesh;
use urbangs_engine::mesh::fusion::Extraction;

use crate::ply_mesh::{PlyMeshError, read_ply_mesh, write_ply_mesh};

pub const KIND: &str = "mesh";
pub const SCHEMA_VERSION: u32 = 1;
pub const PLY_FILE: &str = "mesh.ply";
pub const GLB_FILE: &str = "mesh.glb";
pub const INFO_FILE: &str = "mesh.json";

/// How the mesh was made from depth maps: the extraction and the names of
/// the scene views fused, in order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FusionRecord {
    pub extraction: Extraction,
    pub views: Vec<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum MeshExportError {
    #[error("{path}: {msg}")]
    Invalid { path: String, msg: String },
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Ply(#[from] crate::ply_mesh::PlyMeshError),
}

fn view(
    root: &mut json::Root,
    buffer: json::Index<json::Buffer>,
    offset: usize,
    len: usize,
    target: json::buffer::Target,
) -> json::Index<json::buffer::View> {
    root.push(json::buffer::View {
        buffer,
        byte_length: USize64::from(len),
        byte_offset: Some(USize64::from(offset)),
        byte_stride: None,
        extensions: Default::default(),
        extras: Default::default(),
        name: None,
        target: Some(Valid(target)),
    })
}

fn accessor(
    root: &mut json::Root,
    view: json::Index<json::buffer::View>,
    count: usize,
    component: json::accessor::ComponentType,
    type_: json::accessor::Type,
    normalized: bool,
    bounds: Option<([f32; 3], [f32; 3])>,
) -> json::Index<json::Accessor> {
    root.push(json::Accessor {
        buffer_view: Some(view),
        byte_offset: Some(USize64(0)),
        count: USize64::from(count),
        component_type: Valid(json::accessor::GenericComponentType(component)),
        extensions: Default::default(),
        extras: Default::default(),
        type_: Valid(type_),
        min: bounds.map(|b| json::Value::from(b.0.to_vec())),
        max: bounds.map(|b| json::Value::from(b.1.to_vec())),
        name: None,
        normalized,
        sparse: None,
    })
}

/// Encodes a mesh as binary glTF. Colours default to mid grey when the
/// mesh has none.
pub fn glb_bytes(mesh: &TriangleMesh) -> Result<Vec<u8>, String> {
    let n = mesh.positions.len();
    if n == 0 || mesh.triangles.is_empty() {
        return Err("the mesh is empty; glTF needs at least one triangle".into());
    }
    if !mesh.colors.is_empty() && mesh.colors.len() != n {
        return Err(format!("{} colours for {n} vertices", mesh.colors.len()));
    }
    if let Some(t) = mesh
        .triangles
        .iter()
        .position(|t| t.iter().any(|&v| v as usize >= n))
    {
        return Err(format!("triangle {t} refers to a vertex past {n}"));
    }
    let normals = mesh.vertex_normals();
    let mut bin: Vec<u8> = Vec::with_capacity(n * 28 + mesh.triangles.len() * 12);
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in &mesh.positions {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
            bin.extend_from_slice(&p[k].to_le_bytes());
        }
    }
    let normals_at = bin.len();
    for v in normals.iter().flatten() {
        bin.extend_from_slice(&v.to_le_bytes());
    }
    let colors_at = bin.len();
    for i in 0..n {
        let c = mesh.colors.get(i).copied().unwrap_or([0.5; 3]);
        bin.extend_from_slice(&c.map(quantise));
        bin.push(255);
    }
    let indices_at = bin.len();
    for v in mesh.triangles.iter().flatten() {
        bin.extend_from_slice(&v.to_le_bytes());
    }
    if bin.len() > u32::MAX as usize - 4096 {
        return Err(format!(
            "{} bytes of geometry exceed the 4 GiB limit of .glb",
            bin.len()
        ));
    }

    use json::accessor::{ComponentType as C, Type as T};
    use json::buffer::Target;
    let mut root = json::Root {
        asset: json::Asset {
            generator: Some(format!("urbangs {}", env!("CARGO_PKG_VERSION"))),
            ..Default::default()
        },
        ..Default::default()
    };
    let buffer = root.push(json::Buffer {
        byte_length: USize64::from(bin.len()),
        extensions: Default::default(),
        extras: Default::default(),
        name: None,
        uri: None,
    });
    let pv = view(&mut root, buffer, 0, normals_at, Target::ArrayBuffer);
    let nv = view(
        &mut root,
        buffer,
        normals_at,
        colors_at - normals_at,
        Target::ArrayBuffer,
    );
    let cv = view(
        &mut root,
        buffer,
        colors_at,
        indices_at - colors_at,
        Target::ArrayBuffer,
    );
    let iv = view(
        &mut root,
        buffer,
        indices_at,
        bin.len() - indices_at,
        Target::ElementArrayBuffer,
    );
    let pos = accessor(&mut root, pv, n, C::F32, T::Vec3, false, Some((lo, hi)));
    let nor = accessor(&mut root, nv, n, C::F32, T::Vec3, false, None);
    let col = accessor(&mut root, cv, n, C::U8, T::Vec4, true, None);
    let idx = accessor(
        &mut root,
        iv,
        mesh.triangles.len() * 3,
        C::U32,
        T::Scalar,
        false,
        None,
    );
    let mut attributes = BTreeMap::new();
    attributes.insert(Valid(json::mesh::Semantic::Positions), pos);
    attributes.insert(Valid(json::mesh::Semantic::Normals), nor);
    attributes.insert(Valid(json::mesh::Semantic::Colors(0)), col);
    let gmesh = root.push(json::Mesh {
        extensions: Default::default(),
        extras: Default::default(),
        name: Some("urbangs_mesh".into()),
        primitives: vec![json::mesh::Primitive {
            attributes,
            extensions: Default::default(),
            extras: Default::default(),
            indices: Some(idx),
            material: None,
            mode: Valid(json::mesh::Mode::Triangles),
            targets: None,
        }],
        weights: None,
    });
    let node = root.push(json::Node {
        mesh: Some(gmesh),
        ..Default::default()
    });
    let scene = root.push(json::Scene {
        extensions: Default::default(),
        extras: Default::default(),
        name: None,
        nodes: vec![node],
    });
    root.scene = Some(scene);
    let json_bytes =
        json::serialize::to_vec(&root).map_err(|e| format!("serialising glTF JSON: {e}"))?;
    let glb = gltf::binary::Glb {
        header: gltf::binary::Header {
            magic: *b"glTF",
            version: 2,
            length: 0, // to_writer computes the real length
        },
        json: Cow::Owned(json_bytes),
        bin: Some(Cow::Owned(bin)),
    };
    let mut out = Vec::new();
    glb.to_writer(&mut out)
        .map_err(|e| format!("writing the binary glTF container: {e}"))?;
    Ok(out)
}

pub fn write_glb(path: &Path, mesh: &TriangleMesh) -> Result<(), MeshExportError> {
    let bytes = glb_bytes(mesh).map_err(|msg| MeshExportError::Invalid {
        path: path.display().to_string(),
        msg,
    })?;
    std::fs::write(path, bytes).map_err(|source| MeshExportError::Io {
        path: path.display().to_string(),
        source,
    })
}

/// The mesh of a mesh artifact (its [`PLY_FILE`]).
pub fn read_mesh(dir: &Path) -> Result<TriangleMesh, PlyMeshError> {
    read_ply_mesh(&dir.join(PLY_FILE))
}

/// The [`FusionRecord`] in a mesh artifact's [`INFO_FILE`]; `None` for a
/// mesh written before it was recorded.
pub fn read_fusion_record(dir: &Path) -> Result<Option<FusionRecord>, String> {
    let path = dir.join(INFO_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut info: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    match info.get_mut("fusion").map(serde_json::Value::take) {
        None | Some(serde_json::Value::Null) => Ok(None),
        Some(v) => serde_json::from_value(v)
            .map(Some)
            .map_err(|e| format!("{}: 'fusion': {e}", path.display())),
    }
}

/// Writes `mesh.ply`, `mesh.glb` and `mesh.json` (vertex/triangle counts,
/// the given statistics and the fusion record) into an artifact directory.
pub fn write_mesh_files(
    dir: &Path,
    mesh: &TriangleMesh,
    fusion: &FusionRecord,
    stats: serde_json::Value,
) -> Result<(), MeshExportError> {
    write_ply_mesh(&dir.join(PLY_FILE), mesh)?;
    write_glb(&dir.join(GLB_FILE), mesh)?;
    let info = serde_json::json!({
        "vertices": mesh.positions.len(),
        "triangles": mesh.triangles.len(),
        "stats": stats,
        "fusion": fusion,
    });
    let path = dir.join(INFO_FILE);
    let text = serde_json::to_string_pretty(&info).expect("JSON values serialise");
    std::fs::write(&path, text).map_err(|source| MeshExportError::Io {
        path: path.display().to_string(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ply_mesh::tests::tetra;

    #[test]
    fn glb_reads_back_with_the_gltf_crate() {
        let m = tetra();
        let bytes = glb_bytes(&m).unwrap();
        let (doc, buffers, _) = gltf::import_slice(&bytes).unwrap();
        let prim = doc.meshes().next().unwrap().primitives().next().unwrap();
        let reader = prim.reader(|b| Some(&buffers[b.index()]));
        let pos: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
        assert_eq!(pos, m.positions);
        let idx: Vec<u32> = reader.read_indices().unwrap().into_u32().collect();
        assert_eq!(
            idx,
            m.triangles.iter().flatten().copied().collect::<Vec<_>>()
        );
        let cols: Vec<[u8; 4]> = reader.read_colors(0).unwrap().into_rgba_u8().collect();
        assert_eq!(cols[0], [255, 0, 0, 255]);
        let normals: Vec<[f32; 3]> = reader.read_normals().unwrap().collect();
        assert!(
            normals
                .iter()
                .all(|n| ((n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt() - 1.0).abs() < 1e-6)
        );
    }

    #[test]
    fn empty_and_inconsistent_meshes_are_refused() {
        assert!(glb_bytes(&TriangleMesh::default()).is_err());
        let mut m = tetra();
        m.triangles.push([0, 1, 9]);
        assert!(glb_bytes(&m).unwrap_err().contains("triangle 4"));
    }
}
