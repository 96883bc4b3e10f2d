//! What stages refuse, and how they say it:
//!
//! * a model with NaN or infinite parameters, or with no Gaussians, is
//!   refused by every stage that renders, scores or partitions it, with the
//!   file and the number of bad rows named; a healthy model (as an artifact
//!   or as an INRIA `.ply`) goes through the same stages;
//! * absurd parameter values are refused before anything is read, with the
//!   allowed range, by the stage (`--check-params`, which the runner asks up
//!   front) and at run time where the limit depends on the inputs.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use urbangs_artifacts::manifest::{ArtifactWriter, Producer};
use urbangs_artifacts::model::{self, write_model};
use urbangs_artifacts::scene::Scene;
use urbangs_engine::gaussians::Gaussians;
use urbangs_engine::train::init::from_points;
use urbangs_tests::stage_bin;

struct Fixture {
    _tmp: tempfile::TempDir,
    root: PathBuf,
    scene: PathBuf,
    healthy: Gaussians,
}

/// The tiny city's scene, a model seeded from its SfM points, and a folder
/// for this binary's models and outputs.
fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().to_path_buf();
        let scene = urbangs_tests::tiny_city().scene.clone();
        let s = Scene::read(&scene).unwrap();
        let colors: Vec<[f32; 3]> = s
            .points
            .rgb
            .iter()
            .map(|c| c.map(|v| v as f32 / 255.0))
            .collect();
        let healthy = from_points(&s.points.xyz, &colors, 0);
        Fixture {
            _tmp: tmp,
            root,
            scene,
            healthy,
        }
    })
}

/// Writes `g` as a model artifact named `name`.
fn model_artifact(name: &str, g: &Gaussians) -> PathBuf {
    let dir = fixture().root.join(name);
    std::fs::create_dir_all(&dir).unwrap();
    write_model(&dir, g, serde_json::Value::Null).unwrap();
    ArtifactWriter::new(&dir, model::KIND, model::SCHEMA_VERSION)
        .finish(
            Producer {
                stage: "test".into(),
                executable: "broken_models".into(),
                version: "0".into(),
            },
            None,
            BTreeMap::new(),
            serde_json::Value::Null,
        )
        .unwrap();
    dir
}

/// Runs stage `name` on `model` and the tiny scene into a fresh folder.
fn stage(name: &str, model: &Path, extra: &[&str]) -> Output {
    let out = tempfile::tempdir_in(&fixture().root).unwrap().keep();
    Command::new(stage_bin(&format!("urbangs-{name}")))
        .arg("--model")
        .arg(model)
        .arg("--scene")
        .arg(&fixture().scene)
        .arg("--out")
        .arg(out.join("out"))
        .args(extra)
        .output()
        .unwrap()
}

const STAGES: [(&str, &[&str]); 5] = [
    ("render", &["--views", "test:1"]),
    ("metrics", &[]),
    ("mesh", &["--max-views", "2"]),
    ("sagp", &[]),
    ("partition", &["--visibility", "false"]),
];

fn refused(out: &Output, needles: &[&str]) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "accepted:\n{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    for n in needles {
        assert!(stderr.contains(n), "want {n:?} in:\n{stderr}");
    }
}

#[test]
fn non_finite_parameters_are_refused_naming_the_file_and_the_rows() {
    let mut g = fixture().healthy.clone();
    let n = g.len();
    g.means[3 * 7] = f32::NAN;
    g.opacity_logits[11] = f32::INFINITY;
    g.sh[3 * 20 + 1] = f32::NEG_INFINITY;
    let dir = model_artifact("partly_nan", &g);
    let expect = format!("3 of {n} Gaussians have non-finite parameters");
    for (name, extra) in STAGES {
        refused(
            &stage(name, &dir, extra),
            &["gaussians.safetensors", &expect, "rows 7, 11, 20"],
        );
    }
    // Every parameter NaN: the same refusal, not a black render and a PSNR.
    let mut all = fixture().healthy.clone();
    all.means.fill(f32::NAN);
    all.opacity_logits.fill(f32::NAN);
    let dir = model_artifact("all_nan", &all);
    refused(
        &stage("metrics", &dir, &[]),
        &[&format!("{n} of {n} Gaussians have non-finite parameters")],
    );
    // The same model as an INRIA .ply is checked too.
    refused(
        &stage("render", &dir.join(model::PLY_FILE), &["--views", "test:1"]),
        &["point_cloud.ply", "non-finite parameters"],
    );
}

#[test]
fn a_model_without_gaussians_is_refused() {
    let dir = model_artifact("empty", &Gaussians::empty(0));
    for (name, extra) in STAGES {
        refused(&stage(name, &dir, extra), &["the model has no Gaussians"]);
    }
}

#[test]
fn a_healthy_model_renders_and_scores_as_an_artifact_or_a_ply() {
    let dir = model_artifact("healthy", &fixture().healthy);
    for (name, extra) in STAGES {
        let out = stage(name, &dir, extra);
        urbangs_tests::assert_ok(name, &out);
    }
    // `metrics --model X.ply`: a model file where a directory is expected.
    let out = stage("metrics", &dir.join(model::PLY_FILE), &[]);
    urbangs_tests::assert_ok("metrics --model point_cloud.ply", &out);
    // A path that does not exist says what is expected.
    refused(
        &stage("metrics", &fixture().root.join("nope.ply"), &[]),
        &["no such model", "a model artifact directory"],
    );
}

fn check_params(stage: &str, json: &str) -> Output {
    Command::new(stage_bin(&format!("urbangs-{stage}")))
        .args(["--check-params", json])
        .output()
        .unwrap()
}

#[test]
fn absurd_params_are_refused_with_the_allowed_range() {
    let out = check_params("train", r#"{"iterations": 1000000000}"#);
    assert_eq!(out.status.code(), Some(2));
    refused(&out, &["iterations = 1000000000 is outside 1..=100000000"]);
    for dims in ["[0, 2]", "[2]", "[100, 100]"] {
        let out = check_params("partition", &format!(r#"{{"block_dim": {dims}}}"#));
        assert_eq!(out.status.code(), Some(2), "{dims}");
        refused(&out, &["block_dim"]);
    }
    assert!(
        check_params("partition", r#"{"block_dim": [3, 2]}"#)
            .status
            .success()
    );
    assert!(
        check_params("train", r#"{"iterations": 3000}"#)
            .status
            .success()
    );
    // The import judges its layout, split and resolution before opening a
    // dataset, so a dry run refuses them.
    for (json, why) in [
        (r#"{"kind": "nonsense"}"#, "unknown dataset kind 'nonsense'"),
        (r#"{"resolution": -3}"#, "resolution must be -1"),
        (r#"{"split": "halves"}"#, "halves"),
    ] {
        let out = check_params("colmap-import", json);
        assert_eq!(out.status.code(), Some(2), "{json}");
        refused(&out, &[why]);
    }
    assert!(
        check_params("colmap-import", r#"{"kind": "gauu", "resolution": 2}"#)
            .status
            .success()
    );
    // A type error names the parameter.
    refused(
        &check_params("train", r#"{"iterations": -5}"#),
        &["parameter 'iterations' = -5"],
    );

    // More blocks than the model has Gaussians or the scene training views.
    let dir = model_artifact("for_blocks", &fixture().healthy);
    refused(
        &stage(
            "partition",
            &dir,
            &["--block-dim", "8,8", "--visibility", "false"],
        ),
        &[
            "asks for 64 blocks",
            "training views",
            "use at most 21 blocks",
        ],
    );
}
