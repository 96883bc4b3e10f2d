//! Every bad-input case of the importer gives a clear error that names
//! the file (and offset or line) or the fix, never a panic; repairable
//! input is repaired with a warning.

mod import_support;

use std::fs;

use import_support::*;
use urbangs_artifacts::colmap::synthetic::synthetic_model;
use urbangs_artifacts::colmap::{CameraModel, write_binary};
use urbangs_artifacts::scene::dataset::{DatasetKind, SplitRule};

fn colmap_err(tmp: &std::path::Path) -> String {
    err_text(import(tmp, &options(DatasetKind::Colmap)))
}

#[test]
fn truncated_binary_model_names_file_and_offset() {
    let (tmp, _) = colmap_dataset(4);
    let p = tmp.path().join("sparse/0/images.bin");
    let bytes = fs::read(&p).unwrap();
    fs::write(&p, &bytes[..bytes.len() - 5]).unwrap();
    let e = colmap_err(tmp.path());
    assert!(
        e.contains("images.bin: at byte offset") && e.contains("truncated"),
        "{e}"
    );
}

#[test]
fn malformed_text_line_names_file_and_line() {
    let tmp = tempfile::tempdir().unwrap();
    let m = synthetic_model(&spec(3));
    write_colmap(tmp.path(), &m, true);
    let p = tmp.path().join("sparse/0/points3D.txt");
    let s = fs::read_to_string(&p)
        .unwrap()
        .replacen("\n1 ", "\n1 nan? ", 1);
    fs::write(&p, s).unwrap();
    let e = colmap_err(tmp.path());
    assert!(e.contains("points3D.txt:4:"), "{e}");
}

#[test]
fn missing_images_are_listed_with_a_count() {
    let (tmp, _) = colmap_dataset(10);
    for i in [1, 3, 4, 5, 6, 7, 8] {
        fs::remove_file(tmp.path().join(format!("images/view_{i:05}.png"))).unwrap();
    }
    let e = colmap_err(tmp.path());
    assert!(
        e.contains("7 of 10 images listed in the model are missing from"),
        "{e}"
    );
    assert!(e.contains("view_00001.png, view_00003.png, view_00004.png, view_00005.png, view_00006.png and 2 more"), "{e}");
}

#[test]
fn undefined_camera_id_is_refused() {
    let (tmp, mut m) = colmap_dataset(3);
    m.images.get_mut(&2).unwrap().camera_id = 7;
    write_binary(&m, &tmp.path().join("sparse/0")).unwrap();
    let e = colmap_err(tmp.path());
    assert!(
        e.contains("images.bin") && e.contains("uses camera 7, which cameras.bin does not define"),
        "{e}"
    );
}

#[test]
fn quaternions_are_normalised_or_refused() {
    let (tmp, mut m) = colmap_dataset(3);
    let q = &mut m.images.get_mut(&2).unwrap().qvec;
    *q = q.map(|v| v * 1.01);
    write_binary(&m, &tmp.path().join("sparse/0")).unwrap();
    let (s, _out) = import(tmp.path(), &options(DatasetKind::Colmap)).unwrap();
    assert!(
        s.info
            .warnings
            .iter()
            .any(|w| w.contains("image 2 'view_00001.png': quaternion had norm 1.01")),
        "{:?}",
        s.info.warnings
    );
    let q = s.info.views[1].camera.pose.qvec;
    assert!((q.iter().map(|v| v * v).sum::<f64>() - 1.0).abs() < 1e-12);

    m.images.get_mut(&2).unwrap().qvec = [0.0; 4];
    write_binary(&m, &tmp.path().join("sparse/0")).unwrap();
    let e = colmap_err(tmp.path());
    assert!(
        e.contains("image 2 'view_00001.png' has a zero quaternion"),
        "{e}"
    );

    m.images.get_mut(&2).unwrap().qvec = [f64::NAN, 0.0, 0.0, 1.0];
    write_binary(&m, &tmp.path().join("sparse/0")).unwrap();
    let e = colmap_err(tmp.path());
    assert!(e.contains("non-finite quaternion"), "{e}");
}

#[test]
fn zero_registered_images_is_refused() {
    let (tmp, mut m) = colmap_dataset(3);
    m.images.clear();
    m.points3d.clear();
    write_binary(&m, &tmp.path().join("sparse/0")).unwrap();
    let e = colmap_err(tmp.path());
    assert!(
        e.contains("images.bin: the model has zero registered images"),
        "{e}"
    );
}

#[test]
fn image_size_mismatch_rescales_or_is_refused() {
    let (tmp, m) = colmap_dataset(3);
    // Half-size copy with the same aspect: intrinsics follow the image.
    write_image(&tmp.path().join("images/view_00001.png"), 32, 24);
    let (s, out) = import(tmp.path(), &options(DatasetKind::Colmap)).unwrap();
    assert!(
        s.info
            .warnings
            .iter()
            .any(|w| w.contains("view_00001.png: image is 32x24, camera 1 is 64x48")),
        "{:?}",
        s.info.warnings
    );
    let k = s.info.views[1].camera.intrinsics;
    assert_eq!((k.width, k.height), (32, 24));
    assert!((k.fx - m.cameras[&1].params[0] / 2.0).abs() < 1e-12);
    // The observations of that view follow too.
    let scene = urbangs_artifacts::scene::Scene::read_unchecked(out.path()).unwrap();
    let (pts, xys) = scene.obs.of_view(1);
    assert!(!pts.is_empty());
    for (&p, xy) in pts.iter().zip(xys) {
        let x = scene.points.xyz[p as usize].map(|v| v as f64);
        let (uv, _) = scene.views()[1]
            .camera
            .project(glam::DVec3::from_array(x))
            .unwrap();
        assert!((uv[0] - xy[0] as f64).hypot(uv[1] - xy[1] as f64) < 1e-3);
    }

    write_image(&tmp.path().join("images/view_00002.png"), 64, 64);
    let e = colmap_err(tmp.path());
    assert!(
        e.contains(
            "view_00002.png: image is 64x64 but camera 1 is 64x48 with a different aspect ratio"
        ),
        "{e}"
    );
}

#[test]
fn duplicate_image_names_are_refused() {
    let (tmp, mut m) = colmap_dataset(3);
    m.images.get_mut(&3).unwrap().name = "view_00000.png".into();
    write_binary(&m, &tmp.path().join("sparse/0")).unwrap();
    let e = colmap_err(tmp.path());
    assert!(
        e.contains("1 duplicate image name(s): 'view_00000.png' (image ids 1"),
        "{e}"
    );
}

#[test]
fn empty_points3d_is_allowed_with_a_warning() {
    let (tmp, mut m) = colmap_dataset(3);
    m.points3d.clear();
    for im in m.images.values_mut() {
        im.points2d.iter_mut().for_each(|p| p.point3d_id = None);
    }
    write_binary(&m, &tmp.path().join("sparse/0")).unwrap();
    let (s, _out) = import(tmp.path(), &options(DatasetKind::Colmap)).unwrap();
    assert_eq!(s.info.num_points, 0);
    assert!(s.info.bounds.points.is_none() && s.info.ground.is_none());
    assert!(
        s.info
            .warnings
            .iter()
            .any(|w| w.contains("no 3D points; training will start from a random initialisation"))
    );
}

#[test]
fn fisheye_cameras_point_to_colmap_image_undistorter() {
    let (tmp, mut m) = colmap_dataset(3);
    let c = m.cameras.get_mut(&1).unwrap();
    c.model = CameraModel::OpencvFisheye;
    c.params = vec![50.0, 50.0, 32.0, 24.0, 0.1, 0.0, 0.0, 0.0];
    write_binary(&m, &tmp.path().join("sparse/0")).unwrap();
    let e = colmap_err(tmp.path());
    assert!(
        e.contains("camera 1 uses the OPENCV_FISHEYE model")
            && e.contains("colmap image_undistorter"),
        "{e}"
    );
}

#[test]
fn unknown_kinds_and_missing_folders_say_what_was_expected() {
    let e = err_text(DatasetKind::parse("blender"));
    assert!(
        e.contains(
            "unknown dataset kind 'blender'; supported kinds: colmap, mill19, urbanscene3d, gauu"
        ),
        "{e}"
    );
    let (tmp, _) = colmap_dataset(2);
    let e = err_text(import(tmp.path(), &options(DatasetKind::Mill19)));
    assert!(
        e.contains("train: the folder not found") && e.contains("<root>/train/{images,sparse/0}"),
        "{e}"
    );
    fs::remove_dir_all(tmp.path().join("images")).unwrap();
    let e = colmap_err(tmp.path());
    assert!(
        e.contains("images: the images folder not found") && e.contains("<root>/images/*"),
        "{e}"
    );
    let e = err_text(import(tmp.path(), &options(DatasetKind::Gauu)));
    assert!(e.contains("images"), "{e}");
}

#[test]
fn split_list_with_unknown_names_is_refused() {
    let (tmp, _) = colmap_dataset(3);
    let list = tmp.path().join("test.txt");
    fs::write(&list, "view_00001.png\nnope.png\n").unwrap();
    let mut opts = options(DatasetKind::Colmap);
    opts.split = Some(SplitRule::List { file: list });
    let e = err_text(import(tmp.path(), &opts));
    assert!(
        e.contains("test.txt: 1 test image(s) are not in the model: line 2: 'nope.png'"),
        "{e}"
    );
}

#[test]
fn stage_binary_exits_non_zero_with_the_message() {
    let (tmp, _) = colmap_dataset(2);
    fs::remove_file(tmp.path().join("images/view_00001.png")).unwrap();
    // The output goes beside the dataset: inside it would be refused.
    let outside = tempfile::tempdir().unwrap();
    let out = outside.path().join("out");
    let run = |args: &[&str]| {
        std::process::Command::new(urbangs_tests::stage_bin("urbangs-colmap-import"))
            .arg("--dataset")
            .arg(tmp.path())
            .arg("--out")
            .arg(&out)
            .args(args)
            .output()
            .unwrap()
    };
    let o = run(&[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("1 of 2 images listed in the model are missing") && !err.contains("panicked"),
        "{err}"
    );
    assert!(!out.exists());
    // A bad parameter is refused before the dataset is read (exit 2, as
    // every stage's parameter checks).
    let o = run(&["--kind", "nerf"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown dataset kind 'nerf'"));
    let o = run(&["--resolution", "0"]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("resolution must be -1"));
}
