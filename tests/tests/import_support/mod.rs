//! Builders for the import tests: synthetic datasets on disk in each
//! supported layout, with images whose pixels encode their coordinates.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use glam::DVec3;
use urbangs_artifacts::colmap::synthetic::{SyntheticSpec, synthetic_model};
use urbangs_artifacts::colmap::{Model, write_binary, write_text};
use urbangs_artifacts::scene::dataset::{DatasetKind, LayoutOptions};
use urbangs_artifacts::scene::import::{ImportOptions, ImportSummary, Resolution, import_scene};
use urbangs_artifacts::scene::{Scene, SceneError};

/// Mean and largest distance (px) between each stored observation and the
/// projection of its point through the view's stored camera.
pub fn reprojection(scene: &Scene) -> (f64, f64) {
    let (mut sum, mut max, mut n) = (0.0, 0.0f64, 0usize);
    for (v, view) in scene.views().iter().enumerate() {
        let (pts, xys) = scene.obs.of_view(v);
        for (&p, xy) in pts.iter().zip(xys) {
            let x = scene.points.xyz[p as usize];
            let (uv, _) = view
                .camera
                .project(DVec3::new(x[0] as f64, x[1] as f64, x[2] as f64))
                .expect("observed points lie in front of their camera");
            let e = (uv[0] - xy[0] as f64).hypot(uv[1] - xy[1] as f64);
            sum += e;
            max = max.max(e);
            n += 1;
        }
    }
    (sum / n as f64, max)
}

pub fn spec(images: usize) -> SyntheticSpec {
    SyntheticSpec {
        images,
        points: 300,
        width: 64,
        height: 48,
        ..SyntheticSpec::default()
    }
}

/// An RGB8 PNG of `w × h` whose red/green channels ramp with x/y.
pub fn write_image(path: &Path, w: u32, h: u32) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([(x * 255 / w.max(1)) as u8, (y * 255 / h.max(1)) as u8, 128])
    });
    img.save(path).unwrap();
}

/// `<dir>/images/*` and `<dir>/sparse/0` for `model` (binary or text).
pub fn write_colmap(dir: &Path, model: &Model, text: bool) {
    let sparse = dir.join("sparse/0");
    if text {
        write_text(model, &sparse).unwrap();
    } else {
        write_binary(model, &sparse).unwrap();
    }
    for im in model.images.values() {
        let cam = &model.cameras[&im.camera_id];
        write_image(
            &dir.join("images").join(&im.name),
            cam.width as u32,
            cam.height as u32,
        );
    }
}

pub fn options(kind: DatasetKind) -> ImportOptions {
    ImportOptions {
        kind,
        layout: LayoutOptions::default(),
        split: None,
        resolution: Resolution::MaxWidth(1600),
        masks: None,
    }
}

pub fn import(
    root: &Path,
    opts: &ImportOptions,
) -> Result<(ImportSummary, tempfile::TempDir), SceneError> {
    let out = tempfile::tempdir().unwrap();
    let s = import_scene(root, opts, out.path(), &|_, _| {})?;
    Ok((s, out))
}

/// A plain `colmap` dataset of the synthetic model in a temp dir.
pub fn colmap_dataset(images: usize) -> (tempfile::TempDir, Model) {
    let tmp = tempfile::tempdir().unwrap();
    let model = synthetic_model(&spec(images));
    write_colmap(tmp.path(), &model, false);
    (tmp, model)
}

pub fn err_text<T>(r: Result<T, SceneError>) -> String {
    match r {
        Ok(_) => panic!("bad input was accepted"),
        Err(e) => e.to_string(),
    }
}

pub fn shared(rel: &str) -> PathBuf {
    urbangs_tests::shared_data().join(rel)
}
