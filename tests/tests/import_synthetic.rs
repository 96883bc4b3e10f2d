//! Importing synthetic datasets: the Mill-19 layout the synthetic city
//! writes (train/ + val/ + gt/ + priors/) with zero loss, distorted
//! RADIAL/OPENCV cameras whose observations must stay consistent with the
//! undistorted images, masks, resizing, and the other layouts.

mod import_support;

use std::fs;

use import_support::*;
use urbangs_artifacts::colmap::synthetic::{SyntheticSpec, synthetic_model};
use urbangs_artifacts::colmap::{CameraModel, Model};
use urbangs_artifacts::scene::dataset::{DatasetKind, SplitRule};
use urbangs_artifacts::scene::import::Resolution;
use urbangs_artifacts::scene::{Scene, Split};
use urbangs_engine::undistort::{DistortedCamera, Distortion};

#[test]
fn mill19_layout_of_the_synthetic_city_imports_with_zero_loss() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let train = synthetic_model(&spec(10));
    let mut val = synthetic_model(&SyntheticSpec { seed: 9, ..spec(3) });
    // Distinct names, as the generator writes them.
    for im in val.images.values_mut() {
        im.name = format!("val_{}", im.name);
    }
    write_colmap(&root.join("train"), &train, false);
    write_colmap(&root.join("val"), &val, true);
    for d in ["gt/depth", "gt/normal", "priors/depth"] {
        fs::create_dir_all(root.join(d)).unwrap();
    }
    fs::write(root.join("gt/points.ply"), b"ply\n").unwrap();
    fs::write(root.join("gt/scene.json"), b"{}").unwrap();
    urbangs_artifacts::npy::write_f32(
        &root.join("gt/depth/view_00003.npy"),
        &[48, 64],
        &vec![2.0; 48 * 64],
    )
    .unwrap();

    let (summary, out) = import(root, &options(DatasetKind::Mill19)).unwrap();
    let scene = Scene::read_unchecked(out.path()).unwrap();
    let info = &summary.info;
    assert_eq!(scene.views().len(), 13);
    assert_eq!(scene.split_indices(Split::Test).len(), 3);
    assert!(
        scene
            .views()
            .iter()
            .all(|v| (v.split == Split::Test) == v.name.starts_with("val_"))
    );
    // Train points only, every train observation kept, poses exact.
    assert_eq!(scene.points.len(), train.points3d.len());
    assert_eq!(scene.obs.len(), train.num_observations());
    for v in scene.views() {
        let m: &Model = if v.split == Split::Test { &val } else { &train };
        let im = &m.images[&v.colmap_id];
        assert_eq!(v.camera.pose.tvec, im.tvec);
        for k in 0..4 {
            assert!((v.camera.pose.qvec[k] - im.qvec[k]).abs() < 1e-15);
        }
        let c = &m.cameras[&im.camera_id];
        assert_eq!(v.camera.intrinsics.fx, c.params[0]);
        assert_eq!(
            (v.camera.intrinsics.width, v.camera.intrinsics.height),
            (64, 48)
        );
    }
    assert!(reprojection(&scene).1 < 1e-3);
    // Pinhole images are stored unchanged.
    let img = scene.load_image(0).unwrap();
    let src = image::open(root.join("train/images/view_00000.png"))
        .unwrap()
        .into_rgb8();
    assert!(
        img.data
            .iter()
            .zip(src.as_raw())
            .all(|(a, &b)| (a * 255.0).round() as u8 == b)
    );
    // GT and priors are carried.
    let gt = info.gt.as_ref().expect("gt carried");
    assert_eq!(gt.source, "synthetic");
    assert_eq!(gt.points.as_deref(), Some("gt/points.ply"));
    assert!(out.path().join("gt/points.ply").is_file());
    let v3 = scene
        .views()
        .iter()
        .find(|v| v.name == "view_00003.png")
        .unwrap();
    assert_eq!(v3.gt_depth.as_deref(), Some("gt/depth/view_00003.npy"));
    assert_eq!(info.dataset.priors_dir.as_deref(), Some("priors"));
    assert!(scene.dataset_priors_dir().unwrap().is_dir());
}

/// A dataset whose single camera has lens distortion; keypoints are the
/// distorted projections and the images are rendered through the lens.
fn distorted_dataset(
    model: CameraModel,
    params: Vec<f64>,
    dist: Distortion,
) -> (tempfile::TempDir, Model) {
    let mut m = synthetic_model(&SyntheticSpec {
        width: 160,
        height: 120,
        ..spec(6)
    });
    let pin = m.cameras[&1].params.clone();
    let lens = DistortedCamera {
        width: 160,
        height: 120,
        fx: pin[0],
        fy: pin[1],
        cx: pin[2],
        cy: pin[3],
        distortion: dist,
    };
    let cam = m.cameras.get_mut(&1).unwrap();
    cam.model = model;
    cam.params = params;
    for im in m.images.values_mut() {
        for kp in &mut im.points2d {
            let [u, v] = [(kp.xy[0] - pin[2]) / pin[0], (kp.xy[1] - pin[3]) / pin[1]];
            kp.xy = lens.pixel(u, v);
        }
    }
    let tmp = tempfile::tempdir().unwrap();
    write_colmap(tmp.path(), &m, false);
    (tmp, m)
}

#[test]
fn radial_and_opencv_observations_stay_consistent_after_undistortion() {
    let f = 0.9 * 160.0;
    let cases = [
        (
            CameraModel::SimpleRadial,
            vec![f, 80.0, 60.0, -0.08],
            Distortion {
                k1: -0.08,
                ..Default::default()
            },
        ),
        (
            CameraModel::Radial,
            vec![f, 80.0, 60.0, 0.05, -0.01],
            Distortion {
                k1: 0.05,
                k2: -0.01,
                ..Default::default()
            },
        ),
        (
            CameraModel::Opencv,
            vec![f, f, 80.0, 60.0, -0.1, 0.02, 0.001, -0.002],
            Distortion {
                k1: -0.1,
                k2: 0.02,
                p1: 0.001,
                p2: -0.002,
            },
        ),
    ];
    for (model, params, dist) in cases {
        let (tmp, m) = distorted_dataset(model, params, dist);
        for res in [Resolution::MaxWidth(1600), Resolution::Factor(2.0)] {
            let mut opts = options(DatasetKind::Colmap);
            opts.resolution = res;
            let (_, out) = import(tmp.path(), &opts).unwrap();
            let scene = Scene::read_unchecked(out.path()).unwrap();
            assert_eq!(scene.obs.len(), m.num_observations(), "{model:?}");
            let e = reprojection(&scene).1;
            assert!(e < 1e-3, "{model:?} {res:?}: max reprojection {e} px");
            let k = scene.views()[0].camera.intrinsics;
            let img = scene.load_image(0).unwrap();
            assert_eq!((img.width as u32, img.height as u32), (k.width, k.height));
        }
    }
}

#[test]
fn resolution_rules_scale_images_and_intrinsics() {
    let (tmp, m) = colmap_dataset(4);
    let f = m.cameras[&1].params[0];
    for (res, size) in [
        (Resolution::Factor(4.0), (16, 12)),
        (Resolution::Factor(3.4175), (19, 14)),
        (Resolution::Width(32), (32, 24)),
        (Resolution::MaxWidth(40), (40, 30)),
        (Resolution::MaxWidth(1600), (64, 48)),
    ] {
        let mut opts = options(DatasetKind::Colmap);
        opts.resolution = res;
        let (_, out) = import(tmp.path(), &opts).unwrap();
        let scene = Scene::read_unchecked(out.path()).unwrap();
        let k = scene.views()[1].camera.intrinsics;
        assert_eq!((k.width, k.height), size, "{res:?}");
        assert!((k.fx - f * size.0 as f64 / 64.0).abs() < 1e-9);
        let img = scene.load_image(1).unwrap();
        assert_eq!((img.width as u32, img.height as u32), size);
        assert!(reprojection(&scene).1 < 1e-3);
    }
}

#[test]
fn splits_follow_llff_ratio_and_list_rules() {
    let (tmp, _) = colmap_dataset(20);
    let test_names = |rule: Option<SplitRule>| {
        let mut opts = options(DatasetKind::Colmap);
        opts.split = rule;
        let (s, _out) = import(tmp.path(), &opts).unwrap();
        s.info
            .views
            .iter()
            .filter(|v| v.split == Split::Test)
            .map(|v| v.colmap_id)
            .collect::<Vec<_>>()
    };
    assert_eq!(test_names(None), [1, 9, 17]);
    assert_eq!(
        test_names(Some(SplitRule::Llff { hold: 5 })),
        [1, 6, 11, 16]
    );
    // N = 20, ceil(0.1·20) = 2, step 10.
    assert_eq!(test_names(Some(SplitRule::Ratio { ratio: 0.1 })), [1, 11]);
    let list = tmp.path().join("test.txt");
    fs::write(&list, "# held out\nview_00004.png\n\nview_00007.png\n").unwrap();
    assert_eq!(test_names(Some(SplitRule::List { file: list })), [5, 8]);
    assert!(test_names(Some(SplitRule::None)).is_empty());
}

#[test]
fn masks_are_carried_through_at_the_stored_resolution() {
    let (tmp, _) = colmap_dataset(3);
    let masks = tmp.path().join("masks");
    fs::create_dir_all(&masks).unwrap();
    for i in 0..2 {
        let m =
            image::GrayImage::from_fn(64, 48, |x, _| image::Luma([if x < 32 { 0 } else { 255 }]));
        m.save(masks.join(format!("view_{i:05}.png"))).unwrap();
    }
    let mut opts = options(DatasetKind::Colmap);
    opts.masks = Some(masks);
    opts.resolution = Resolution::Factor(2.0);
    let (s, out) = import(tmp.path(), &opts).unwrap();
    assert!(
        s.info
            .warnings
            .iter()
            .any(|w| w.contains("1 of 3 views have no mask")),
        "{:?}",
        s.info.warnings
    );
    let scene = Scene::read_unchecked(out.path()).unwrap();
    let m = scene.load_mask(0).unwrap().unwrap();
    assert_eq!((m.width, m.height), (32, 24));
    assert_eq!(m.pixel(2, 10)[0], 0.0);
    assert_eq!(m.pixel(30, 10)[0], 1.0);
    assert!(scene.load_mask(2).unwrap().is_none());
}

#[test]
fn gauu_layout_carries_the_lidar_cloud_and_transform() {
    let tmp = tempfile::tempdir().unwrap();
    let m = synthetic_model(&spec(4));
    write_colmap(tmp.path(), &m, true);
    fs::rename(tmp.path().join("images"), tmp.path().join("images_2")).unwrap();
    fs::write(
        tmp.path().join("Campus_lidar.ply"),
        b"ply\nformat ascii 1.0\n",
    )
    .unwrap();
    fs::write(
        tmp.path().join("transform.txt"),
        "2 0 0 1\n0 2 0 0\n0 0 2 0\n0 0 0 1\n",
    )
    .unwrap();
    let (s, out) = import(tmp.path(), &options(DatasetKind::Gauu)).unwrap();
    let gt = s.info.gt.unwrap();
    assert_eq!(gt.source, "lidar");
    assert_eq!(gt.transform[0], [2.0, 0.0, 0.0, 1.0]);
    assert!(out.path().join("gt/lidar.ply").is_file());
    assert_eq!(s.info.views.len(), 4);
}

#[test]
fn distorted_camera_with_downscaled_image_files_stays_consistent() {
    let f = 0.9 * 160.0;
    let (tmp, m) = distorted_dataset(
        CameraModel::Opencv,
        vec![f, f, 80.0, 60.0, -0.1, 0.02, 0.001, -0.002],
        Distortion {
            k1: -0.1,
            k2: 0.02,
            p1: 0.001,
            p2: -0.002,
        },
    );
    // The dataset ships half-size images (like GauU-Scene's images_2).
    for im in m.images.values() {
        write_image(&tmp.path().join("images").join(&im.name), 80, 60);
    }
    let mut opts = options(DatasetKind::Colmap);
    opts.resolution = Resolution::Factor(2.0);
    let (s, out) = import(tmp.path(), &opts).unwrap();
    assert!(
        s.info
            .warnings
            .iter()
            .any(|w| w.contains("intrinsics rescaled"))
    );
    let scene = Scene::read_unchecked(out.path()).unwrap();
    let k = scene.views()[0].camera.intrinsics;
    assert!(k.width <= 41 && k.width >= 38, "{k:?}");
    let img = scene.load_image(0).unwrap();
    assert_eq!((img.width as u32, img.height as u32), (k.width, k.height));
    assert!(reprojection(&scene).1 < 1e-3);
}
