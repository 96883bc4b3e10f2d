//! `urbangs-mesh` end to end on the tiny synthetic city: generate →
//! import → a short coarse training → mesh, then compare the mesh with the
//! city's exact surface samples (`gt/points.ply`) and check the bad-input
//! paths name what to fix.

use std::path::Path;

use urbangs_artifacts::ply_mesh::read_ply_mesh;
use urbangs_artifacts::scene::Scene;
use urbangs_engine::metrics::geometry::PointIndex;
use urbangs_tests::{run_stage, run_stage_ok, tiny_trained_city};

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

#[test]
fn fused_mesh_lies_on_the_synthetic_city() {
    let city = tiny_trained_city();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("mesh");
    let t = std::time::Instant::now();
    run_stage_ok(
        "urbangs-mesh",
        [
            "--model",
            s(&city.model),
            "--scene",
            s(city.scene),
            "--out",
            s(&out),
        ],
    );
    let mesh_s = t.elapsed().as_secs_f64();
    assert!(out.join("mesh.glb").is_file());
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("mesh.json")).unwrap()).unwrap();
    let stats = &info["stats"];
    let voxel = stats["tsdf"]["voxel_length"].as_f64().unwrap();
    let mesh = read_ply_mesh(&out.join("mesh.ply")).unwrap();
    assert_eq!(
        info["vertices"].as_u64().unwrap() as usize,
        mesh.positions.len()
    );
    assert!(stats["views_used"].as_u64().unwrap() > 0);
    assert!(stats["blocks"].as_u64().unwrap() > 0);

    // GT surface samples, mapped into the COLMAP frame.
    let scene = Scene::read(city.scene).unwrap();
    let gt = scene
        .load_gt_points()
        .unwrap()
        .expect("synthetic scenes carry GT");
    let index = PointIndex::new(&gt.points).unwrap();
    let verts: Vec<[f64; 3]> = (0..mesh.positions.len() as u32)
        .map(|i| mesh.vertex(i).to_array())
        .collect();
    let mut d = index.distances(&verts);
    d.sort_by(f64::total_cmp);
    let median = d[d.len() / 2];
    let p90 = d[d.len() * 9 / 10];
    eprintln!(
        "mesh: {} vertices, {} triangles, voxel {voxel:.4}, {} blocks, stage {mesh_s:.1} s; \
         vertex→GT median {median:.4} ({:.2} voxels), p90 {p90:.4}",
        mesh.positions.len(),
        mesh.triangles.len(),
        stats["blocks"],
        median / voxel
    );
    // A 100-iteration coarse model is rough, so the bound is loose; a wrong
    // frame, a flipped depth or an unmasked background puts the median many
    // voxels off.
    assert!(
        median < 3.0 * voxel,
        "median vertex→GT distance {median} is more than 3 voxels ({voxel})"
    );
}

#[test]
fn bad_parameters_are_refused_with_a_hint() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nothing");
    let out = dir.path().join("m");
    let mesh = |extra: &[&str]| {
        let mut args = vec![
            "--model",
            s(&missing),
            "--scene",
            s(&missing),
            "--out",
            s(&out),
        ];
        args.extend_from_slice(extra);
        let o = run_stage("urbangs-mesh", args);
        assert!(!o.status.success());
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let err = mesh(&[]);
    assert!(err.contains("nothing"), "error should name the path: {err}");
    let err = mesh(&["--depth", "mean"]);
    assert!(err.contains("intersection or median"), "{err}");
}
