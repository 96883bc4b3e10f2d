//! The mesh export end to end: fuse analytic depth maps of a sphere, run
//! marching cubes and clean-up, write `mesh.ply` / `mesh.glb`, read the PLY
//! back, and run the Khronos glTF validator on the `.glb`.
//!
//! The validator is the npm package in `tools/gltf-validator` (install with
//! `npm ci --prefix tools/gltf-validator`). Without it the test skips
//! loudly, unless `URBANGS_REQUIRE_TOOLS=1`, when it fails.

use std::process::Command;

use glam::DVec3;
use urbangs_artifacts::mesh::{
    FusionRecord, GLB_FILE, PLY_FILE, read_fusion_record, write_mesh_files,
};
use urbangs_artifacts::ply_mesh::read_ply_mesh;
use urbangs_engine::mesh::TriangleMesh;
use urbangs_engine::mesh::fusion::Extraction;
use urbangs_engine::mesh::postprocess::{CleanupOptions, clean_mesh};
use urbangs_engine::mesh::tsdf::{TsdfParams, TsdfVolume};
use urbangs_tests::analytic::{render_spheres, ring};
use urbangs_tests::workspace_root;

/// A fused, cleaned sphere of radius 0.5 coloured by its normal.
fn sphere_mesh() -> TriangleMesh {
    let mut vol = TsdfVolume::new(TsdfParams {
        voxel_length: 0.03,
        sdf_trunc: 0.09,
        depth_trunc: 5.0,
    })
    .unwrap();
    for cam in ring(6, 2.0, 0.6, 80, 60, 80.0) {
        let (depth, color) = render_spheres(&cam, &[(DVec3::ZERO, 0.5)]);
        vol.integrate(&cam, &depth, Some(&color)).unwrap();
    }
    clean_mesh(&vol.extract_mesh(), &CleanupOptions::default()).0
}

#[test]
fn mesh_files_round_trip_and_glb_passes_the_khronos_validator() {
    let mesh = sphere_mesh();
    assert!(mesh.triangles.len() > 500);
    let dir = tempfile::tempdir().unwrap();
    let fusion = FusionRecord {
        extraction: Extraction {
            tsdf: TsdfParams {
                voxel_length: 0.03,
                sdf_trunc: 0.09,
                depth_trunc: 5.0,
            },
            cleanup: CleanupOptions::default(),
        },
        views: vec!["a.png".into(), "b.png".into()],
    };
    write_mesh_files(
        dir.path(),
        &mesh,
        &fusion,
        serde_json::json!({"test": true}),
    )
    .unwrap();
    assert_eq!(read_fusion_record(dir.path()).unwrap(), Some(fusion));
    let back = read_ply_mesh(&dir.path().join(PLY_FILE)).unwrap();
    assert_eq!(back.positions, mesh.positions);
    assert_eq!(back.triangles, mesh.triangles);

    let tool = workspace_root().join("tools/gltf-validator");
    let require = std::env::var("URBANGS_REQUIRE_TOOLS").is_ok_and(|v| v == "1");
    if !tool.join("node_modules/gltf-validator").is_dir() {
        assert!(
            !require,
            "URBANGS_REQUIRE_TOOLS=1 but the glTF validator is not installed; run `npm ci --prefix tools/gltf-validator`"
        );
        eprintln!(
            "SKIPPED: glTF validator not installed (run `npm ci --prefix tools/gltf-validator`); only the Rust-side checks ran"
        );
        return;
    }
    let out = Command::new("node")
        .arg(tool.join("validate.js"))
        .arg(dir.path().join(GLB_FILE))
        .output()
        .expect("running node (needed by the glTF validator)");
    let report = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "glTF validator reported problems:\n{report}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_str(&report).unwrap();
    assert_eq!(v["issues"]["numErrors"], 0);
    assert_eq!(v["info"]["drawCallCount"], 1, "{report}");
}
