//! Structure from motion on real photos: the lund_door fixture's 12 JPEGs
//! without their model, run once through the repository's `pipeline.yaml`
//! with `dataset.kind=images` (COLMAP at a small `max_image_size`, tiny
//! images and few iterations for training), for two checks:
//!
//! * the sfm artifact: at least 11 of the 12 photos registered, a mean
//!   reprojection error under 1 px (COLMAP's figure in `sfm.json`, and our
//!   own projection of every observation), and after a least-squares
//!   similarity alignment of the camera centres to the fixture's model,
//!   centres within 1 % of the scene's extent and rotations within 1°;
//! * the run reaches the report, which shows `sfm.json`'s numbers exactly.
//!
//! The photos are copied into a sub-folder of a temporary directory (the
//! fixture stays untouched, and the sub-folder is part of the image names).
//! The stage's own errors are checked by hand-runs. Without COLMAP these
//! tests skip loudly, unless `URBANGS_REQUIRE_TOOLS=1`.

mod runner_common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use glam::{DMat3, DQuat, DVec3};
use runner_common::{Env, Run, jobs};
use urbangs_artifacts::colmap::{CameraModel, Image, Model, read_model};
use urbangs_artifacts::sfm::colmap_cli::{Colmap, INSTALL_HINT, PROGRAM_ENV};
use urbangs_artifacts::sfm::summary::SfmSummary;
use urbangs_engine::metrics::icp::fit_similarity;

/// Feature extraction at this size keeps COLMAP to well under a minute on
/// two cores, with sub-pixel errors at full resolution.
const MAX_IMAGE_SIZE: &str = "480";
const SUBFOLDER: &str = "door";

fn colmap_available() -> bool {
    urbangs_tests::tool_available(Colmap::locate().is_ok(), "COLMAP", INSTALL_HINT)
}

fn lund_door() -> PathBuf {
    urbangs_tests::shared_data().join("lund_door")
}

struct PhotoRun {
    env: Env,
    run: Run,
}

/// The pipeline run from photos, made once for the tests that read it.
fn photo_run() -> &'static PhotoRun {
    static RUN: OnceLock<PhotoRun> = OnceLock::new();
    RUN.get_or_init(|| {
        let yaml = std::fs::read_to_string(urbangs_tests::workspace_root().join("pipeline.yaml"))
            .expect("reading pipeline.yaml");
        let mut env = Env::new(&yaml);
        env.stage_path = Some(
            urbangs_tests::stage_bin("urbangs-sfm")
                .parent()
                .expect("bin dir")
                .to_path_buf(),
        );
        let photos = env.path("photos").join(SUBFOLDER);
        std::fs::create_dir_all(&photos).unwrap();
        for e in std::fs::read_dir(lund_door().join("images")).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), photos.join(e.file_name())).unwrap();
        }
        let dataset = format!("dataset.path={}", env.path("photos").display());
        let sets = [
            dataset.as_str(),
            "dataset.kind=images",
            &format!("sfm.max_image_size={MAX_IMAGE_SIZE}"),
            "import.resolution=8",
            "coarse.iterations=30",
            "refine.iterations=10",
            "partition.block_dim=[2,1]",
            "partition.min_views=1",
            "mesh.max_views=4",
            "report.mesh_preview_size=160x120",
            "report.viewer_triangles=2000",
        ];
        let mut args: Vec<&str> = sets.iter().flat_map(|s| ["--set", *s]).collect();
        args.extend(["--jobs", "2"]);
        let start = std::time::Instant::now();
        let run = env.run(&args);
        eprintln!(
            "pipeline from photos: {:.1} s",
            start.elapsed().as_secs_f64()
        );
        PhotoRun { env, run }
    })
}

/// `(rotation world→camera, centre)` of an image.
fn pose(img: &Image) -> (DMat3, DVec3) {
    let [w, x, y, z] = img.qvec;
    let r = DMat3::from_quat(DQuat::from_xyzw(x, y, z, w).normalize());
    let t = DVec3::from_array(img.tvec);
    (r, -(r.transpose() * t))
}

/// The file name of an image (the model names it with its sub-folder).
fn file_name(img: &Image) -> &str {
    img.name.rsplit('/').next().unwrap_or(&img.name)
}

/// Mean distance between every observation and its point's projection,
/// with COLMAP's SIMPLE_RADIAL model.
fn reprojection_error(m: &Model) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for p in m.points3d.values() {
        let x = DVec3::from_array(p.xyz);
        for t in &p.track {
            let img = &m.images[&t.image_id];
            let cam = &m.cameras[&img.camera_id];
            assert_eq!(cam.model, CameraModel::SimpleRadial);
            let [f, cx, cy, k] = cam.params[..] else {
                panic!("SIMPLE_RADIAL has 4 parameters")
            };
            let (r, c) = pose(img);
            let xc = r * (x - c);
            let (u, v) = (xc.x / xc.z, xc.y / xc.z);
            let d = 1.0 + k * (u * u + v * v);
            let obs = img.points2d[t.point2d_idx as usize].xy;
            sum += (f * u * d + cx - obs[0]).hypot(f * v * d + cy - obs[1]);
            n += 1;
        }
    }
    sum / n as f64
}

fn sfm_artifact(env: &Env) -> PathBuf {
    let dirs = env.artifacts("sfm");
    assert_eq!(dirs.len(), 1, "one sfm artifact expected: {dirs:?}");
    dirs[0].clone()
}

#[test]
fn sfm_recovers_the_lund_door_cameras_from_its_photos() {
    if !colmap_available() {
        return;
    }
    let PhotoRun { env, run } = photo_run();
    let sfm_job = jobs(run.record.as_ref().expect("a run record"))
        .into_iter()
        .find(|(l, _)| l == "sfm")
        .map(|(_, j)| j);
    assert_eq!(
        sfm_job.as_ref().map(|j| j["state"].clone()),
        Some("executed".into()),
        "the sfm stage did not run:\n{}\n{}",
        run.stdout,
        run.stderr
    );
    // COLMAP's progress lines became progress events, and its own log is
    // in the stage log.
    for msg in [
        "12/12 features: photos done",
        "matching: blocks of photo pairs done",
        "mapping: photos registered",
    ] {
        assert!(
            run.stdout.contains(msg),
            "no progress '{msg}':\n{}",
            run.stdout
        );
    }
    let log = std::fs::read_to_string(sfm_job.unwrap()["log"].as_str().expect("the sfm job's log"))
        .unwrap();
    assert!(log.contains("Processed file [12/12]") && log.contains("Bundle adjustment report"));

    let dir = sfm_artifact(env);
    let summary = SfmSummary::read(&dir).unwrap();
    let model = read_model(&dir.join("sparse/0")).unwrap();
    let gt = read_model(&lund_door().join("sparse/0")).unwrap();

    assert_eq!(summary.images_given, 12);
    assert_eq!(summary.images_registered, model.images.len());
    assert!(
        summary.images_registered >= 11,
        "only {} of 12 photos registered: {:?}",
        summary.images_registered,
        summary.left_out
    );
    assert!(model.images.values().all(|i| i.name.starts_with("door/")));
    let ours = reprojection_error(&model);
    eprintln!(
        "sfm: {} of 12 registered, {} points, mean track length {:.2}, mean reprojection error {:.3} px (sfm.json) / {ours:.3} px (reprojected here)",
        summary.images_registered,
        summary.points,
        summary.mean_track_length,
        summary.mean_reprojection_error_px
    );
    assert!(summary.mean_reprojection_error_px < 1.0);
    assert!(ours < 1.0, "mean reprojection error {ours} px");
    // COLMAP's per-point errors are means of the same distances.
    assert!(
        (ours - summary.mean_reprojection_error_px).abs() < 0.05,
        "{ours} vs {}",
        summary.mean_reprojection_error_px
    );

    let gt_by_name: BTreeMap<&str, &Image> =
        gt.images.values().map(|i| (i.name.as_str(), i)).collect();
    let pairs: Vec<(&Image, &Image)> = model
        .images
        .values()
        .map(|i| (i, gt_by_name[file_name(i)]))
        .collect();
    let src: Vec<DVec3> = pairs.iter().map(|(a, _)| pose(a).1).collect();
    let dst: Vec<DVec3> = pairs.iter().map(|(_, b)| pose(b).1).collect();
    let sim = fit_similarity(&src, &dst, true).expect("the centres are not collinear");
    let q = sim.rotation_matrix();

    let (lo, hi) = gt.points3d.values().fold(
        (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
        |(lo, hi), p| {
            let x = DVec3::from_array(p.xyz);
            (lo.min(x), hi.max(x))
        },
    );
    let extent = (hi - lo).length();
    let (mut worst_centre, mut worst_angle) = (0.0f64, 0.0f64);
    for ((a, b), s) in pairs.iter().zip(&src) {
        let aligned = DVec3::from_array(sim.apply(&s.to_array()));
        worst_centre = worst_centre.max((aligned - pose(b).1).length());
        // World→camera in the fixture's frame: R_ours · Qᵀ.
        let r = pose(a).0 * q.transpose();
        let diff = pose(b).0 * r.transpose();
        let cos = ((diff.x_axis.x + diff.y_axis.y + diff.z_axis.z - 1.0) / 2.0).clamp(-1.0, 1.0);
        worst_angle = worst_angle.max(cos.acos().to_degrees());
    }
    eprintln!(
        "after the similarity (scale {:.4}): worst centre error {:.4} ({:.3} % of the scene extent {extent:.2}), worst rotation error {worst_angle:.3}°",
        sim.scale,
        worst_centre,
        100.0 * worst_centre / extent
    );
    assert!(
        worst_centre < 0.01 * extent,
        "centre error {worst_centre} ≥ 1 % of {extent}"
    );
    assert!(worst_angle < 1.0, "rotation error {worst_angle}°");
}

#[test]
fn pipeline_runs_from_photos_to_a_report_with_the_sfm_summary() {
    if !colmap_available() {
        return;
    }
    let PhotoRun { env, run } = photo_run();
    run.assert_ok();
    let summary = SfmSummary::read(&sfm_artifact(env)).unwrap();
    let report = jobs(run.record.as_ref().unwrap())
        .into_iter()
        .find(|(l, _)| l == "report")
        .map(|(_, j)| PathBuf::from(j["artifact"].as_str().unwrap()))
        .expect("a report job");
    let html = std::fs::read_to_string(report.join("report.html")).unwrap();
    assert!(html.contains("id=\"sfm\""), "no SfM section");
    for (key, value) in [
        ("images_registered", summary.images_registered.to_string()),
        ("images_given", summary.images_given.to_string()),
        ("points", summary.points.to_string()),
        (
            "mean_reprojection_error_px",
            summary.mean_reprojection_error_px.to_string(),
        ),
        ("mean_track_length", summary.mean_track_length.to_string()),
    ] {
        let cell = format!("data-key=\"{key}\" data-value=\"{value}\"");
        assert!(html.contains(&cell), "the report lacks {cell}");
    }
    // The import read sfm's output as a COLMAP dataset.
    let scene = env.artifacts("import");
    let info = std::fs::read_to_string(scene[0].join("scene.json")).unwrap();
    assert!(info.contains("\"colmap\""), "{info:.400}");
}

/// `urbangs-sfm --images DIR --out OUT` by hand, with `env` set.
fn hand_run(photos: &Path, out: &Path, env: &[(&str, &str)]) -> (i32, String) {
    let mut c = Command::new(urbangs_tests::stage_bin("urbangs-sfm"));
    c.arg("--images").arg(photos).arg("--out").arg(out);
    for (k, v) in env {
        c.env(k, v);
    }
    let o = c.output().expect("running urbangs-sfm");
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// A PNG of uniform noise: SIFT finds features, no two photos match.
fn noise_png(path: &Path, seed: u32) {
    let mut s = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
    let img = image::RgbImage::from_fn(160, 120, |_, _| {
        let mut px = [0u8; 3];
        for c in &mut px {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            *c = (s >> 24) as u8;
        }
        image::Rgb(px)
    });
    img.save(path).unwrap();
}

#[test]
fn sfm_errors_say_what_to_change() {
    let tmp = tempfile::tempdir().unwrap();
    let photos = tmp.path().join("photos");
    std::fs::create_dir(&photos).unwrap();
    for i in 0..2 {
        noise_png(&photos.join(format!("n{i}.png")), i);
    }
    std::fs::write(photos.join("notes.txt"), "not a photo").unwrap();
    let out = tmp.path().join("out");

    let (code, err) = hand_run(&photos, &out, &[]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("2 photo(s) found") && err.contains("at least 3"),
        "{err}"
    );

    // Parameters that cannot work are refused up front (the runner asks
    // every stage before a run starts).
    for (params, says) in [
        (
            r#"{"camera_model": "FISHEYE9"}"#,
            "not a COLMAP camera model",
        ),
        (r#"{"matcher": "vocab"}"#, "matcher 'vocab'"),
        (
            r#"{"colmap_options": ["Mapper"]}"#,
            "must be Section.name=value",
        ),
        (
            r#"{"matcher": "exhaustive", "colmap_options": ["SpatialMatching.max_distance=5"]}"#,
            "for another matcher",
        ),
    ] {
        let o = Command::new(urbangs_tests::stage_bin("urbangs-sfm"))
            .args(["--check-params", params])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{params}: {err}");
        assert!(err.contains(says), "{params}: {err}");
    }
    let ok = Command::new(urbangs_tests::stage_bin("urbangs-sfm"))
        .args([
            "--check-params",
            r#"{"colmap_options": ["SequentialMatching.overlap=5"]}"#,
        ])
        .output()
        .unwrap();
    urbangs_tests::assert_ok("urbangs-sfm --check-params", &ok);

    noise_png(&photos.join("n2.png"), 2);
    let (code, err) = hand_run(&photos, &out, &[(PROGRAM_ENV, "/nonexistent/colmap")]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("COLMAP not found") && err.contains("apt-get install colmap"),
        "{err}"
    );
    assert!(!out.exists());

    if !colmap_available() {
        return;
    }
    let (code, err) = hand_run(&photos, &out, &[]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("COLMAP registered no photo"), "{err}");
    assert!(!out.exists(), "a failed run left {}", out.display());
    // Nothing was written into the photos folder.
    let mut left: Vec<String> = std::fs::read_dir(&photos)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    left.sort();
    assert_eq!(left, ["n0.png", "n1.png", "n2.png", "notes.txt"]);
}

/// A stand-in `colmap` that only prints a version banner.
fn fake_colmap(dir: &Path, version: &str) -> PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let path = dir.join(format!("colmap-{version}"));
    std::fs::write(
        &path,
        format!("#!/bin/sh\necho 'COLMAP {version} -- Structure-from-Motion'\n"),
    )
    .unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
    path
}

#[test]
fn another_colmap_version_is_another_cache_key() {
    let yaml = "dataset: {path: @/photos, kind: images, convert: {images: {stage: sfm, kind: colmap}}}\n\
                stages:\n  sfm: {run: sfm, inputs: {images: $dataset}}\n";
    let mut env = Env::new(yaml);
    env.stage_path = Some(
        urbangs_tests::stage_bin("urbangs-sfm")
            .parent()
            .expect("bin dir")
            .to_path_buf(),
    );
    std::fs::create_dir(env.path("photos")).unwrap();
    for i in 0..3 {
        noise_png(&env.path(&format!("photos/n{i}.png")), i);
    }
    let key = |colmap: &Path| -> String {
        let out = env
            .command()
            .env(PROGRAM_ENV, colmap)
            .arg("status")
            .arg(env.pipeline())
            .arg("--workspace")
            .arg(env.ws())
            .arg("--json")
            .output()
            .unwrap();
        urbangs_tests::assert_ok("urbangs status --json", &out);
        let rows: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
        let sfm = rows
            .into_iter()
            .find(|r| r["stage"] == "sfm")
            .expect("an sfm row");
        sfm["key"].as_str().expect("a key").to_owned()
    };
    let (a, b) = (
        fake_colmap(env.root(), "3.8"),
        fake_colmap(env.root(), "3.9"),
    );
    let k38 = key(&a);
    assert_eq!(k38, key(&a));
    assert_ne!(k38, key(&b), "the COLMAP version is not in the key");
}
