//! `urbangs-align-priors` end to end on the synthetic city (`tiny`):
//! generate → import → align, then compare the aligned depth of the
//! artifact with the exact GT depth, and check the bad-input paths.

use std::path::Path;
use std::process::{Command, Output};

use urbangs_artifacts::npy;
use urbangs_artifacts::priors::Priors;
use urbangs_artifacts::scene::Scene;
use urbangs_engine::priors::align::median_in_place;
use urbangs_tests::{assert_ok, tiny_city};

fn align(out: &Path, args: &[&str]) -> Output {
    let scene = &tiny_city().scene;
    Command::new(urbangs_tests::stage_bin("urbangs-align-priors"))
        .arg("--scene")
        .arg(scene)
        .arg("--out")
        .arg(out)
        .args(args)
        .output()
        .unwrap()
}

/// Pooled median relative error of the artifact's depth against GT.
fn depth_error(priors: &Priors, scene: &Scene) -> (f64, usize) {
    let mut e = Vec::new();
    let mut views = 0;
    for v in scene.views() {
        let Some(pv) = priors.load_view(&v.name).unwrap() else {
            continue;
        };
        let Some(d) = pv.depth else { continue };
        views += 1;
        let gt = npy::read_f32(&scene.dir.join(v.gt_depth.as_ref().unwrap())).unwrap();
        assert_eq!(gt.data.len(), d.data.len());
        for ((&z, &g), &ok) in d.data.iter().zip(&gt.data).zip(&pv.depth_valid) {
            if ok && g > 0.0 {
                e.push(((z - g).abs() / g) as f64);
            }
        }
    }
    (median_in_place(&mut e), views)
}

#[test]
fn stage_aligns_the_synthetic_priors_and_reports_every_view() {
    let (ds, scene_dir) = (&tiny_city().dataset, &tiny_city().scene);
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("priors");
    let o = align(&out, &["--dataset", ds.to_str().unwrap()]);
    assert_ok("urbangs-align-priors", &o);
    let scene = Scene::read(scene_dir).unwrap();
    let p = Priors::open(&out).unwrap();
    p.manifest.verify(&out).unwrap();
    let a = &p.alignment;
    assert_eq!(a.views_total, scene.views().len());
    assert_eq!(a.views_with_normal, scene.views().len());
    // Every view is either aligned or listed with its reason.
    assert_eq!(a.views_with_depth + a.dropped.len(), scene.views().len());
    let (err, views) = depth_error(&p, &scene);
    eprintln!(
        "align-priors on tiny: {views} of {} views aligned, median relative depth error {err:.4}; dropped: {:?}",
        scene.views().len(),
        a.dropped
            .iter()
            .map(|d| (&d.name, &d.message))
            .collect::<Vec<_>>()
    );
    assert!(
        views * 10 >= scene.views().len() * 8,
        "{views} views aligned"
    );
    assert!(err < 0.05, "median relative error {err}");
    // Normals: unit, towards the camera for a DSINE-like prior.
    for r in &a.views {
        assert!(
            r.normals_facing_away.unwrap() < 0.1,
            "{}: {:?}",
            r.name,
            r.normals_facing_away
        );
    }

    // median-mad runs too, and the wrong orientation is flagged in the report.
    let out2 = tmp.path().join("mm");
    let o = align(
        &out2,
        &[
            "--dataset",
            ds.to_str().unwrap(),
            "--method",
            "median-mad",
            "--normal-orientation",
            "away",
        ],
    );
    assert_ok("urbangs-align-priors", &o);
    assert!(String::from_utf8_lossy(&o.stderr).contains("pointing away"));
    let p2 = Priors::open(&out2).unwrap();
    assert_eq!(p2.alignment.method.as_deref(), Some("median-mad"));
    assert!(
        p2.alignment
            .views
            .iter()
            .all(|r| r.normals_facing_away.unwrap() > 0.9)
    );
}

#[test]
fn missing_and_bad_prior_files() {
    let ds = &tiny_city().dataset;
    let tmp = tempfile::tempdir().unwrap();
    // A copy of the priors with one depth map removed, one with the wrong
    // aspect ratio.
    let depth = tmp.path().join("depth");
    std::fs::create_dir_all(&depth).unwrap();
    let mut files: Vec<_> = std::fs::read_dir(ds.join("priors/depth"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    for f in &files[1..] {
        std::fs::copy(f, depth.join(f.file_name().unwrap())).unwrap();
    }
    let out = tmp.path().join("p1");
    let o = align(&out, &["--depth-dir", depth.to_str().unwrap()]);
    assert_ok("urbangs-align-priors", &o);
    let p = Priors::open(&out).unwrap();
    assert_eq!(p.alignment.missing_depth.len(), 1);
    assert!(
        p.alignment
            .dropped
            .iter()
            .any(|d| d.message.contains("no prior map"))
    );

    let bad = depth.join(files[1].file_name().unwrap());
    npy::write_f32(&bad, &[10, 10], &[0.5; 100]).unwrap();
    let o = align(
        &tmp.path().join("p2"),
        &["--depth-dir", depth.to_str().unwrap()],
    );
    assert_eq!(o.status.code(), Some(1));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains(bad.file_name().unwrap().to_str().unwrap()) && e.contains("aspect"),
        "{e}"
    );

    std::fs::write(&bad, b"garbage").unwrap();
    let o = align(
        &tmp.path().join("p3"),
        &["--depth-dir", depth.to_str().unwrap()],
    );
    assert_eq!(o.status.code(), Some(1));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains(bad.file_name().unwrap().to_str().unwrap()),
        "{e}"
    );

    let o = align(
        &tmp.path().join("p4"),
        &["--depth-dir", "/nonexistent/depth"],
    );
    assert_ne!(o.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent/depth"));
}
