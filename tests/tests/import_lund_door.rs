//! Importing the real lund_door fixture (SIMPLE_RADIAL, text model): counts,
//! the LLFF split, reprojection after undistortion, image content at the
//! observations, and the whole stage binary with its manifest.

mod import_support;

use glam::DVec3;
use import_support::{import, options, reprojection, shared};
use urbangs_artifacts::scene::dataset::DatasetKind;
use urbangs_artifacts::scene::import::Resolution;
use urbangs_artifacts::scene::{Scene, Split};

/// Mean and max pixel distance between each observation and the
/// projection of its point through the view's pinhole camera.
#[test]
fn lund_door_imports_with_sub_half_pixel_reprojection() {
    let mut opts = options(DatasetKind::Colmap);
    opts.resolution = Resolution::Factor(4.0);
    let (summary, out) = import(&shared("lund_door"), &opts).unwrap();
    let scene = Scene::read_unchecked(out.path()).unwrap();
    assert_eq!(summary.info, scene.info);
    assert_eq!(scene.views().len(), 12);
    assert_eq!(scene.points.len(), 11384);
    assert_eq!(scene.obs.len(), 73327);
    assert!(scene.info.warnings.is_empty(), "{:?}", scene.info.warnings);
    let test: Vec<&str> = scene
        .views()
        .iter()
        .filter(|v| v.split == Split::Test)
        .map(|v| v.name.as_str())
        .collect();
    assert_eq!(test, ["DSC_0001.JPG", "DSC_0009.JPG"]);

    // Undistorted to a pinhole that keeps the valid FOV (barrel: wider),
    // then a quarter of the size.
    let k = scene.views()[0].camera.intrinsics;
    assert_eq!((k.width, k.height), (325, 487));
    assert!((k.fx - 2435.38 / 4.0).abs() < 1.0, "{k:?}");

    // Distances scale with the image, so compare at full resolution: the
    // fixture's README measures 0.356 px mean on the distorted model.
    let (mean, max) = reprojection(&scene);
    let (mean, max) = (mean * 4.0, max * 4.0);
    eprintln!("lund_door reprojection after undistortion: mean {mean:.4} px, max {max:.3} px");
    assert!(mean < 0.5, "mean reprojection error {mean} px");
    assert!(
        (mean - 0.356).abs() < 0.03,
        "mean {mean} px far from the README's 0.356"
    );
    assert!(max < 5.0, "max {max}");

    // The undistorted image shows the right colour at the observations:
    // far closer to the point colours than the same pixels shifted away.
    let (mut at, mut off, mut n) = (0.0f64, 0.0f64, 0usize);
    for v in [0usize, 5] {
        let img = scene.load_image(v).unwrap();
        assert_eq!((img.width as u32, img.height as u32), (k.width, k.height));
        let (pts, xys) = scene.obs.of_view(v);
        for (&p, xy) in pts.iter().zip(xys) {
            let (x, y) = (xy[0] as usize, xy[1] as usize);
            if x < 10 || y < 10 || x + 10 >= img.width || y + 10 >= img.height {
                continue;
            }
            let c = scene.points.rgb[p as usize];
            let diff = |px: &[f32]| {
                (0..3)
                    .map(|i| (px[i] as f64 - c[i] as f64 / 255.0).abs())
                    .sum::<f64>()
                    / 3.0
            };
            at += diff(img.pixel(x, y));
            off += diff(img.pixel(x + 9, y - 9));
            n += 1;
        }
    }
    let (at, off) = (at / n as f64, off / n as f64);
    eprintln!("colour error at observations {at:.4}, shifted by 9 px {off:.4}");
    assert!(
        at < 0.08 && at < 0.6 * off,
        "colour error at observations {at}, shifted {off}"
    );
}

#[test]
fn stage_binary_writes_a_readable_scene_artifact() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("scene");
    urbangs_tests::run_ok(
        std::process::Command::new(urbangs_tests::stage_bin("urbangs-colmap-import"))
            .arg("--dataset")
            .arg(shared("lund_door"))
            .args([
                "--kind",
                "colmap",
                "--width",
                "200",
                "--split",
                "ratio",
                "--eval-ratio",
                "0.25",
            ])
            .arg("--out")
            .arg(&out),
    );
    let scene = Scene::read(&out).unwrap();
    urbangs_artifacts::manifest::Manifest::read(&out)
        .unwrap()
        .verify(&out)
        .unwrap();
    assert_eq!(scene.views()[0].camera.intrinsics.width, 200);
    // CityGaussian's step rule: N = 12, ceil(0.25·12) = 3, step 4 → ids 1, 5, 9.
    let test: Vec<u32> = scene
        .views()
        .iter()
        .filter(|v| v.split == Split::Test)
        .map(|v| v.colmap_id)
        .collect();
    assert_eq!(test, [1, 5, 9]);
    let up = DVec3::from_array(scene.info.up);
    assert!((up.length() - 1.0).abs() < 1e-9);
    // The door photos are upright: COLMAP's −y is roughly up.
    assert!(up.dot(DVec3::NEG_Y) > 0.9, "{up}");
}
