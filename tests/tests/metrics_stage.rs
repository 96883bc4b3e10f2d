//! `urbangs-metrics` end to end on the tiny synthetic city: synth → import →
//! a short coarse training → metrics, with and without the LPIPS weights.
//! The means in metrics.json are the means of its per-view values, LPIPS
//! is a real distance when the weights are given and `null` (with a note)
//! when they are not, and the geometry scores are absent without a mesh.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

/// Runs the metrics stage without `$URBANGS_LPIPS_WEIGHTS`, so that the
/// built-in weights are the default.
fn metrics(args: &[&str]) {
    urbangs_tests::run_ok(
        Command::new(urbangs_tests::stage_bin("urbangs-metrics"))
            .args(args)
            .env_remove("URBANGS_LPIPS_WEIGHTS"),
    );
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

fn read(dir: &Path) -> Value {
    let text = std::fs::read_to_string(dir.join("metrics.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

#[test]
fn metrics_of_a_short_training_on_the_tiny_city() {
    let city = urbangs_tests::tiny_trained_city();
    let tmp = tempfile::tempdir().unwrap();
    let t = |n: &str| -> PathBuf { tmp.path().join(n) };
    let weights = urbangs_tests::shared_data().join("lpips/alexnet_lpips_v0.1.safetensors");
    metrics(&[
        "--model",
        s(&city.model),
        "--scene",
        s(city.scene),
        "--lpips-weights",
        s(&weights),
        "--out",
        s(&t("m1")),
    ]);
    let m = read(&t("m1"));
    for key in [
        "psnr",
        "ssim",
        "lpips",
        "precision",
        "recall",
        "f1",
        "num_gaussians",
        "model_bytes",
    ] {
        assert!(m.get(key).is_some(), "metrics.json lacks '{key}': {m}");
    }
    let views = m["views"].as_array().expect("per-view values");
    assert!(!views.is_empty());
    let mean =
        |k: &str| views.iter().map(|v| v[k].as_f64().unwrap()).sum::<f64>() / views.len() as f64;
    let psnr = m["psnr"].as_f64().expect("PSNR is a number");
    assert!(psnr.is_finite() && psnr > 5.0, "PSNR {psnr}");
    assert!((psnr - mean("psnr")).abs() < 1e-9, "{m}");
    let ssim = m["ssim"].as_f64().unwrap();
    assert!(ssim > 0.0 && ssim < 1.0 && (ssim - mean("ssim")).abs() < 1e-9);
    let lpips = m["lpips"].as_f64().expect("LPIPS with weights is a number");
    assert!(lpips > 0.0 && lpips < 1.0, "LPIPS {lpips}");
    assert!((lpips - mean("lpips")).abs() < 1e-9);
    assert!(m["num_gaussians"].as_u64().unwrap() > 0);
    let size = std::fs::metadata(city.model.join("gaussians.safetensors"))
        .unwrap()
        .len();
    assert_eq!(m["model_bytes"].as_u64(), Some(size));
    // No mesh wired in: the geometry scores are absent, and say why.
    assert!(m["f1"].is_null() && m["precision"].is_null());
    let notes = m["notes"].to_string();
    assert!(notes.contains("no mesh"), "{notes}");
    assert!(t("m1").join("metrics.md").is_file());
    // renders/<stem>.png is the render and the ground truth side by side.
    let scene = urbangs_artifacts::scene::Scene::read(city.scene).unwrap();
    let v = scene
        .views()
        .iter()
        .position(|v| v.name == views[0]["name"].as_str().unwrap())
        .unwrap();
    let reference = scene.load_image(v).unwrap();
    let stem = scene.views()[v].stem();
    let png = image::open(t("m1").join("renders").join(format!("{stem}.png")))
        .unwrap()
        .into_rgb8();
    assert_eq!(
        (png.width() as usize, png.height() as usize),
        (2 * reference.width, reference.height)
    );
    let right = png.get_pixel(reference.width as u32 + 3, 5);
    let expect =
        |c: usize| (reference.data[(5 * reference.width + 3) * 3 + c] * 255.0).round() as u8;
    assert_eq!(right.0, [expect(0), expect(1), expect(2)]);

    // Without a weights file (and without the environment variable) the
    // built-in weights give exactly the fixture's LPIPS; turned off, LPIPS
    // is absent, not 0, and the other scores are unchanged.
    let (model, scene) = (&city.model, city.scene);
    let no_weights = |out: &str, extra: &[&str]| {
        let dir = t(out);
        let mut args = vec![
            "--model",
            s(model),
            "--scene",
            s(scene),
            "--save-renders",
            "false",
            "--out",
            s(&dir),
        ];
        args.extend_from_slice(extra);
        metrics(&args);
        read(&dir)
    };
    let m2 = no_weights("m2", &[]);
    assert_eq!(m2["lpips"], m["lpips"], "built-in weights: {m2}");
    assert_eq!(m2["psnr"], m["psnr"]);
    assert!(!t("m2").join("renders").exists());
    let m3 = no_weights("m3", &["--lpips", "false"]);
    assert!(m3["lpips"].is_null(), "{m3}");
    assert!(m3["views"][0]["lpips"].is_null());
    assert_eq!(m3["psnr"], m["psnr"]);
    assert!(m3["notes"].to_string().contains("lpips: absent"));
}

/// `$URBANGS_LPIPS_WEIGHTS` is the default of `lpips_weights`, so it is in
/// the params the runner resolves from `--describe`, and thereby in the
/// metrics stage's cache key: setting it reruns the metrics.
#[test]
fn lpips_env_is_the_params_default() {
    let describe = |env: Option<&str>| -> Value {
        let mut c = Command::new(urbangs_tests::stage_bin("urbangs-metrics"));
        c.arg("--describe");
        match env {
            Some(v) => c.env("URBANGS_LPIPS_WEIGHTS", v),
            None => c.env_remove("URBANGS_LPIPS_WEIGHTS"),
        };
        let out = c.output().unwrap();
        assert!(out.status.success());
        serde_json::from_slice(&out.stdout).unwrap()
    };
    assert_eq!(describe(None)["params"]["lpips_weights"], Value::Null);
    assert_eq!(
        describe(Some("/weights/alex.safetensors"))["params"]["lpips_weights"],
        "/weights/alex.safetensors"
    );
}
