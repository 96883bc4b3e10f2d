//! The oracle row of the geometry scores on the tiny synthetic city: the
//! mesh stage's extraction rerun on the GT depth maps of the views it
//! fused, scored like the mesh. With the evaluation crop the generator
//! writes (the GT's extent) the oracle is close to 1; without it the ground
//! beyond the GT counts against precision and the oracle falls to about
//! half, which is what the crop fixes. A scene without GT depth gets no
//! oracle, with the reason in the notes.

use std::path::Path;

use serde_json::Value;
use urbangs_artifacts::manifest::MANIFEST_FILE;
use urbangs_tests::{copy_dir, run_stage_ok, tiny_trained_city};

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

/// The metrics stage on the trained tiny city's model and `mesh`, without
/// renders or LPIPS (not what is tested here).
fn metrics(scene: &Path, mesh: &Path, out: &Path, extra: &[&str]) -> Value {
    let model = &tiny_trained_city().model;
    let mut args = vec![
        "--model",
        s(model),
        "--scene",
        s(scene),
        "--mesh",
        s(mesh),
        "--lpips",
        "false",
        "--save-renders",
        "false",
        "--out",
        s(out),
    ];
    args.extend_from_slice(extra);
    run_stage_ok("urbangs-metrics", args);
    serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap()
}

fn num(m: &Value, key: &str) -> f64 {
    m[key]
        .as_f64()
        .unwrap_or_else(|| panic!("'{key}' is not a number: {m}"))
}

/// Imports the synthetic-city folder `dataset` (mill19 layout) to `out`.
fn import(dataset: &Path, out: &Path) {
    run_stage_ok(
        "urbangs-colmap-import",
        ["--kind", "mill19", "--dataset", s(dataset), "--out", s(out)],
    );
}

#[test]
fn oracle_f1_on_the_tiny_city_and_without_gt_depth() {
    let city = tiny_trained_city();
    let tmp = tempfile::tempdir().unwrap();
    let t = |n: &str| tmp.path().join(n);
    run_stage_ok(
        "urbangs-mesh",
        [
            "--model",
            s(&city.model),
            "--scene",
            s(city.scene),
            "--out",
            s(&t("mesh")),
        ],
    );

    let m = metrics(city.scene, &t("mesh"), &t("m"), &[]);
    let (f1, oracle) = (num(&m, "f1"), num(&m, "f1_oracle"));
    eprintln!(
        "tiny city: F1 {f1:.4} (P {:.4} R {:.4}), oracle F1 {oracle:.4} (P {:.4} R {:.4})",
        num(&m, "precision"),
        num(&m, "recall"),
        num(&m, "precision_oracle"),
        num(&m, "recall_oracle")
    );
    assert!(oracle >= 0.9, "the oracle F1 {oracle} is below 0.9: {m}");
    assert!(num(&m, "precision_oracle") >= 0.9 && num(&m, "recall_oracle") >= 0.9);
    assert!(
        (num(&m, "f1_over_oracle") - f1 / oracle).abs() < 1e-12,
        "{m}"
    );
    let notes = m["notes"].to_string();
    assert!(notes.contains("evaluation crop"), "{notes}");
    let md = std::fs::read_to_string(t("m").join("metrics.md")).unwrap();
    assert!(md.contains("F1 oracle"), "{md}");
    assert!(
        md.contains(&format!(
            "| {f1:.3} | {oracle:.3} | {:.3} |",
            num(&m, "f1_over_oracle")
        )),
        "{md}"
    );

    // The protocol without the crop: the meshes reach over ground the GT
    // points do not cover, and even exact depth scores about half.
    let uncropped = metrics(
        city.scene,
        &t("mesh"),
        &t("m-uncropped"),
        &["--scene-crop", "false"],
    );
    let u = num(&uncropped, "f1_oracle");
    eprintln!(
        "without the crop: oracle F1 {u:.4} (P {:.4} R {:.4})",
        num(&uncropped, "precision_oracle"),
        num(&uncropped, "recall_oracle")
    );
    assert!(u < 0.7, "uncropped oracle F1 {u}");
    assert!(!uncropped["notes"].to_string().contains("evaluation crop"));

    // A scene without GT depth maps (a real dataset's case): the mesh is
    // still scored, the oracle is absent and says why.
    let dataset = t("dataset");
    copy_dir(city.dataset, &dataset);
    std::fs::remove_dir_all(dataset.join("gt/depth")).unwrap();
    // A hand-edited folder, not the synth stage's artifact any more.
    std::fs::remove_file(dataset.join(MANIFEST_FILE)).unwrap();
    let scene = t("scene");
    import(&dataset, &scene);
    let n = metrics(&scene, &t("mesh"), &t("m-no-depth"), &[]);
    assert!(n["f1"].is_f64(), "{n}");
    assert!(
        n["f1_oracle"].is_null() && n["f1_over_oracle"].is_null(),
        "{n}"
    );
    assert!(n["precision_oracle"].is_null() && n["recall_oracle"].is_null());
    let notes = n["notes"].to_string();
    assert!(
        notes.contains("f1_oracle: absent, the scene has no GT depth maps"),
        "{notes}"
    );
}

/// The oracle of the `small` city (the default pipeline's, 320×240, 105
/// training views) with the mesh stage's default extraction of every
/// training view and the metrics stage's default evaluation: the scene's
/// crop. It needs no model, only the scene; about a minute on two cores
/// (`cargo test -p urbangs-tests --test metrics_oracle -- --ignored`).
#[test]
#[ignore = "generates the small city (about a minute)"]
fn oracle_f1_on_the_small_city() {
    use urbangs_artifacts::scene::{Scene, Split};
    use urbangs_engine::mesh::fusion::{Extraction, default_params_for};
    use urbangs_engine::mesh::postprocess::CleanupOptions;
    use urbangs_engine::metrics::geometry::GeometryEvalOptions;
    use urbangs_engine::metrics::oracle::OracleFusion;

    let tmp = tempfile::tempdir().unwrap();
    let (dataset, scene_dir) = (tmp.path().join("dataset"), tmp.path().join("scene"));
    run_stage_ok(
        "urbangs-synth",
        ["--preset", "small", "--seed", "0", "--out", s(&dataset)],
    );
    import(&dataset, &scene_dir);
    let scene = Scene::read(&scene_dir).unwrap();
    let train = scene.split_indices(Split::Train);
    let radius = scene.info.bounds.camera_radius;
    let extraction = Extraction {
        tsdf: default_params_for(radius, train.iter().map(|&v| &scene.views()[v].camera)),
        cleanup: CleanupOptions::default(),
    };
    let mut fusion = OracleFusion::new(extraction).unwrap();
    for &v in &train {
        let k = scene.views()[v].camera.intrinsics;
        let depth = scene
            .load_gt_depth(v, k.width as usize, k.height as usize)
            .unwrap()
            .expect("the small city has GT depth at the stored size");
        fusion.add(&scene.views()[v].camera, &depth.data).unwrap();
    }
    let gt = scene.load_gt_points().unwrap().unwrap().points;
    let crop = scene.info.gt.as_ref().and_then(|g| g.crop.clone());
    assert!(crop.is_some(), "the generator writes the evaluation crop");
    let opts = GeometryEvalOptions {
        crop,
        ..Default::default()
    };
    let r = fusion.score(&gt, &opts).unwrap().report;
    eprintln!(
        "small city oracle: P {:.4} R {:.4} F1 {:.4} at dTau {:.4} ({} / {} points)",
        r.precision, r.recall, r.f1, r.dtau, r.n_pred, r.n_gt
    );
    assert!(r.f1 >= 0.9, "{r:?}");
}
