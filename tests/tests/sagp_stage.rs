//! `urbangs-sagp` end to end on the tiny synthetic city with a hand-built
//! model: Gaussians on a lattice inside the sparse-point box (seen by the
//! training views) plus a few far outside every frustum (never hit). Checks
//! the counts, that the never-hit ones go first, the threshold rule, the
//! report, that the output reads back as a model, and bad params.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use urbangs_artifacts::manifest::{ArtifactWriter, Producer};
use urbangs_artifacts::model::{read_model, write_model};
use urbangs_artifacts::scene::{Scene, Split};
use urbangs_engine::camera::Camera;
use urbangs_engine::gaussians::Gaussians;
use urbangs_engine::raster::{CpuRasterizer, RenderOptions};
use urbangs_engine::sagp::visibility::accumulate;
use urbangs_tests::{assert_ok, tiny_city};

fn stage_bin() -> PathBuf {
    urbangs_tests::stage_bin("urbangs-sagp")
}

fn publish(dir: &Path, kind: &str, schema: u32) {
    ArtifactWriter::new(dir, kind, schema)
        .finish(
            Producer {
                stage: "test".into(),
                executable: "test".into(),
                version: "0".into(),
            },
            None,
            Default::default(),
            serde_json::Value::Null,
        )
        .unwrap();
}

/// Lattice Gaussians seen by the views; the last `FAR` are far away.
const FAR: usize = 6;

struct Fixture {
    _dir: tempfile::TempDir,
    scene: PathBuf,
    model: PathBuf,
    gaussians: Gaussians,
    /// Indices with no hit in any training view (computed, not assumed).
    unseen: Vec<usize>,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let scene_dir = tiny_city().scene.clone();
        let scene = Scene::read(&scene_dir).unwrap();
        let b = scene.info.bounds.points.expect("tiny has points");
        let mut g = Gaussians::empty(0);
        let steps = 8;
        let mut k = 0;
        for i in 0..steps {
            for j in 0..steps {
                for l in 0..3 {
                    let t = |a: usize, n: usize, d: usize| {
                        (b.min[d] + (a as f64 + 0.5) / n as f64 * (b.max[d] - b.min[d])) as f32
                    };
                    let p = [t(i, steps, 0), t(j, steps, 1), t(l, 3, 2)];
                    let ext = ((b.max[0] - b.min[0]) / steps as f64 / 4.0).ln() as f32;
                    // Every other Gaussian faint: the threshold test's count.
                    let logit = if k % 2 == 0 { 2.0 } else { -3.0 };
                    g.push(p, [ext; 3], [1.0, 0.0, 0.0, 0.0], logit, &[0.2; 3]);
                    k += 1;
                }
            }
        }
        let c = scene.info.bounds.camera_center;
        let r = scene.info.bounds.camera_radius.max(1.0) * 200.0;
        for d in 0..3 {
            for s in [-1.0, 1.0] {
                let mut p = [c[0] as f32, c[1] as f32, c[2] as f32];
                p[d] += (s * r) as f32;
                g.push(p, [-1.0; 3], [1.0, 0.0, 0.0, 0.0], 2.0, &[0.2; 3]);
            }
        }
        let model = dir.path().join("model");
        std::fs::create_dir_all(&model).unwrap();
        write_model(&model, &g, serde_json::json!({"hand_built": true})).unwrap();
        publish(
            &model,
            urbangs_artifacts::model::KIND,
            urbangs_artifacts::model::SCHEMA_VERSION,
        );
        let cams: Vec<&Camera> = scene
            .split_indices(Split::Train)
            .into_iter()
            .map(|i| &scene.views()[i].camera)
            .collect();
        let vis = accumulate(
            &CpuRasterizer,
            &g,
            &cams,
            &RenderOptions::default(),
            |_, _| {},
        )
        .unwrap();
        let unseen = (0..g.len()).filter(|&i| vis.hits[i] == 0).collect();
        Fixture {
            _dir: dir,
            scene: scene_dir,
            model,
            gaussians: g,
            unseen,
        }
    })
}

fn run(out: &Path, args: &[&str]) -> Output {
    let f = fixture();
    Command::new(stage_bin())
        .arg("--scene")
        .arg(&f.scene)
        .arg("--model")
        .arg(&f.model)
        .arg("--out")
        .arg(out)
        .args(args)
        .output()
        .unwrap()
}

fn has_mean(g: &Gaussians, p: [f32; 3]) -> bool {
    (0..g.len()).any(|i| g.mean(i) == p)
}

#[test]
fn sagp_prunes_the_fraction_and_the_unseen_first() {
    let f = fixture();
    let n = f.gaussians.len();
    // Some far Gaussians are outside every frustum (oblique views may
    // see others near the horizon); most lattice ones are seen.
    assert!(
        (n - FAR..n).any(|i| f.unseen.contains(&i)),
        "every far Gaussian was hit"
    );
    assert!(f.unseen.len() < n / 2, "{} of {n} unseen", f.unseen.len());

    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("pruned");
    let o = run(&out, &["--fraction", "0.25"]);
    assert_ok("urbangs-sagp", &o);
    let (g, info) = read_model(&out).unwrap();
    let want = n - (0.25 * n as f64).round() as usize;
    assert_eq!(g.len(), want);
    assert_eq!(info.gaussians, want);
    for &i in &f.unseen {
        assert!(
            !has_mean(&g, f.gaussians.mean(i)),
            "unseen Gaussian {i} kept"
        );
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sagp_report.json")).unwrap())
            .unwrap();
    assert_eq!(report["gaussians_before"], n);
    assert_eq!(report["gaussians_after"], want);
    assert_eq!(report["unseen_gaussians"], f.unseen.len());
    assert_eq!(report["unseen_pruned"], f.unseen.len());
    assert_eq!(report["grid"]["gaussians"], n);
    let counts = report["histogram"]["counts"].as_array().unwrap();
    let total: u64 = counts.iter().map(|c| c.as_u64().unwrap()).sum();
    assert_eq!(total as usize, n);
    assert!(
        std::fs::read_to_string(out.join("sagp_histogram.svg"))
            .unwrap()
            .starts_with("<svg")
    );

    // LightGaussian's significance is zero for the unseen too.
    let out = tmp.path().join("lg");
    let o = run(&out, &["--method", "lightgaussian", "--fraction", "0.1"]);
    assert_ok("urbangs-sagp", &o);
    let (g, _) = read_model(&out).unwrap();
    assert_eq!(g.len(), n - (0.1 * n as f64).round() as usize);
    for &i in &f.unseen {
        assert!(
            !has_mean(&g, f.gaussians.mean(i)),
            "unseen Gaussian {i} kept"
        );
    }
}

#[test]
fn threshold_rule_prunes_exactly_the_faint_ones() {
    let f = fixture();
    let n = f.gaussians.len();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("op");
    let o = run(
        &out,
        &[
            "--method",
            "opacity",
            "--rule",
            "threshold",
            "--threshold",
            "0.1",
        ],
    );
    assert_ok("urbangs-sagp", &o);
    let (g, _) = read_model(&out).unwrap();
    let faint = (0..n)
        .filter(|&i| f.gaussians.opacity_logits[i] < 0.0)
        .count();
    assert_eq!(g.len(), n - faint);
    assert!(g.opacity_logits.iter().all(|&a| a > 0.0));
}

#[test]
fn bad_params_are_refused_with_the_reason() {
    let tmp = tempfile::tempdir().unwrap();
    for (args, want) in [
        (&["--rule", "median"][..], "rule must be"),
        (&["--fraction", "1.5"][..], "fraction must be in [0, 1]"),
        (&["--method", "random"][..], "random"),
    ] {
        let o = run(&tmp.path().join("x"), args);
        assert!(!o.status.success());
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains(want), "{args:?}: {e}");
    }
}
