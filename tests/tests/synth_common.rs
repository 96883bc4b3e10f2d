//! Shared by the `synth_*` tests: builds `urbangs-synth` when missing and
//! generates datasets into temporary directories.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use glam::DVec3;
use urbangs_artifacts::colmap::{self, Model};
use urbangs_engine::camera::{Camera, Intrinsics, Pose};

/// Path of the stage executable (built on first use).
pub fn synth_bin() -> PathBuf {
    urbangs_tests::stage_bin("urbangs-synth")
}

pub fn run_synth(out: &Path, args: &[&str]) -> Output {
    Command::new(synth_bin())
        .arg("--out")
        .arg(out)
        .args(args)
        .output()
        .expect("running urbangs-synth")
}

/// Generates a dataset, panicking with the stage's stderr on failure.
pub fn generate(out: &Path, args: &[&str]) {
    urbangs_tests::assert_ok(format!("urbangs-synth {args:?}"), &run_synth(out, args));
}

/// The tiny preset, seed 0, with text models, generated once per test binary.
pub fn tiny_dataset() -> &'static Path {
    static DIR: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    let (_, root) = DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("ds");
        generate(&root, &["--preset", "tiny", "--seed", "0", "--text"]);
        (dir, root)
    });
    root
}

pub fn read_split(root: &Path, split: &str) -> Model {
    colmap::read_binary(&root.join(split).join("sparse/0")).unwrap()
}

/// The engine camera of a COLMAP image (PINHOLE camera).
pub fn camera(model: &Model, image_id: u32) -> Camera {
    let img = &model.images[&image_id];
    let cam = &model.cameras[&img.camera_id];
    assert_eq!(cam.model, colmap::CameraModel::Pinhole);
    let p = &cam.params;
    Camera {
        intrinsics: Intrinsics {
            width: cam.width as u32,
            height: cam.height as u32,
            fx: p[0],
            fy: p[1],
            cx: p[2],
            cy: p[3],
        },
        pose: Pose {
            qvec: img.qvec,
            tvec: img.tvec,
        },
    }
}

/// World point seen at pixel centre `(x, y)` with z-depth `z`.
pub fn unproject(cam: &Camera, x: usize, y: usize, z: f64) -> DVec3 {
    let pc = cam.ray_camera(x as f64 + 0.5, y as f64 + 0.5) * z;
    cam.pose.rotation().transpose() * (pc - cam.pose.translation())
}

pub fn scene_json(root: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(root.join("gt/scene.json")).unwrap()).unwrap()
}
