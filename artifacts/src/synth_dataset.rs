//! The synthetic city on disk: the `dataset` artifact `urbangs-synth`
//! writes, in the Mill-19 layout the importer reads, with exact ground
//! truth and simulated priors beside it. The city itself is
//! `urbangs_engine::synth`; this module only converts to the file formats.
//!
//! ```text
//! DIR/train/images/*.png  train/sparse/0/{cameras,images,points3D}.bin (+ .txt on request)
//! DIR/val/images/*.png    val/sparse/0/...   (poses only, no points)
//! DIR/gt/depth/<stem>.npy   z-depth HxW float32, 0 = sky
//! DIR/gt/normal/<stem>.npy  camera-frame normals HxWx3 float32 towards the camera, 0 = sky
//! DIR/gt/points.ply  DIR/gt/mesh.ply  DIR/gt/scene.json (with the evaluation crop)
//! DIR/priors/depth/<stem>.npy   relative inverse depth in [0, 1]
//! DIR/priors/normal/<stem>.npy  noisy camera-frame normals
//! DIR/preview/{rgb,depth,normal}.png  one view with colour-mapped GT
//! ```

use std::path::{Path, PathBuf};

use urbangs_engine::image::ImageF32;
use urbangs_engine::synth::gt::{SurfacePoint, TriMesh};
use urbangs_engine::synth::render::ViewRender;
use urbangs_engine::synth::{SfmModel, Split, Synth, View};
use urbangs_engine::viz::{inverse_depth_preview, normal_preview};

use crate::colmap::{self, ColmapError};
use crate::npy::{self, NpyError};
use crate::ply_mesh::{PlyContents, PlyMeshError, write_ply};
use crate::png::{PngError, save_png};

pub const KIND: &str = "dataset";
pub const SCHEMA_VERSION: u32 = 1;

/// The folders of the layout, created before anything is written.
pub const DIRS: [&str; 9] = [
    "train/images",
    "train/sparse/0",
    "val/images",
    "val/sparse/0",
    "gt/depth",
    "gt/normal",
    "priors/depth",
    "priors/normal",
    "preview",
];

#[derive(Debug, thiserror::Error)]
pub enum SynthDatasetError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Npy(#[from] NpyError),
    #[error(transparent)]
    Png(#[from] PngError),
    #[error(transparent)]
    Ply(#[from] PlyMeshError),
    #[error(transparent)]
    Colmap(#[from] ColmapError),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> SynthDatasetError + '_ {
    move |source| SynthDatasetError::Io {
        path: path.to_owned(),
        source,
    }
}

/// Creates the [`DIRS`] under `out`.
pub fn create_dirs(out: &Path) -> Result<(), SynthDatasetError> {
    for d in DIRS {
        let dir = out.join(d);
        std::fs::create_dir_all(&dir).map_err(io(&dir))?;
    }
    Ok(())
}

/// The layout's folder of a split.
pub fn split_dir(split: Split) -> &'static str {
    match split {
        Split::Train => "train",
        Split::Val => "val",
    }
}

/// Writes one view: its image, GT depth and normals, and the priors
/// (`prior_depth`, `prior_normal`) simulated from them.
pub fn write_view(
    out: &Path,
    view: &View,
    r: &ViewRender,
    prior_depth: &[f32],
    prior_normal: &[f32],
) -> Result<(), SynthDatasetError> {
    let (w, h) = (r.rgb.width, r.rgb.height);
    let stem = &view.stem;
    let image = out
        .join(split_dir(view.split))
        .join("images")
        .join(format!("{stem}.png"));
    save_png(&r.rgb, &image)?;
    npy::write_f32(&out.join(format!("gt/depth/{stem}.npy")), &[h, w], &r.depth)?;
    npy::write_f32(
        &out.join(format!("gt/normal/{stem}.npy")),
        &[h, w, 3],
        &r.normal,
    )?;
    npy::write_f32(
        &out.join(format!("priors/depth/{stem}.npy")),
        &[h, w],
        prior_depth,
    )?;
    npy::write_f32(
        &out.join(format!("priors/normal/{stem}.npy")),
        &[h, w, 3],
        prior_normal,
    )?;
    Ok(())
}

/// `rgb.png`, `depth.png` and `normal.png` of one view into `dir`.
pub fn write_previews(dir: &Path, r: &ViewRender) -> Result<(), SynthDatasetError> {
    let (w, h) = (r.rgb.width, r.rgb.height);
    save_png(&r.rgb, &dir.join("rgb.png"))?;
    let depth = ImageF32::from_vec(w, h, 1, r.depth.clone());
    save_png(&inverse_depth_preview(&depth), &dir.join("depth.png"))?;
    // Normals as colours: x → red, −y (up) → green, −z (towards camera) → blue.
    let shown: Vec<f32> = r
        .normal
        .chunks_exact(3)
        .flat_map(|n| [n[0], -n[1], -n[2]])
        .collect();
    let shown = ImageF32::from_vec(w, h, 3, shown);
    save_png(&normal_preview(&shown), &dir.join("normal.png"))?;
    Ok(())
}

/// COLMAP model of one split: one shared PINHOLE camera (id 1), images
/// numbered from 1 in flight order, and — for the training split — the
/// simulated points with their tracks and colours.
pub fn colmap_model(views: &[&View], sfm: Option<(&SfmModel, &[[u8; 3]])>) -> colmap::Model {
    let mut model = colmap::Model::default();
    let Some(first) = views.first() else {
        return model;
    };
    let k = first.camera.intrinsics;
    model.cameras.insert(
        1,
        colmap::Camera {
            id: 1,
            model: colmap::CameraModel::Pinhole,
            width: k.width as u64,
            height: k.height as u64,
            params: vec![k.fx, k.fy, k.cx, k.cy],
        },
    );
    for (ordinal, v) in views.iter().enumerate() {
        let points2d = match sfm {
            Some((s, _)) => s.keypoints[ordinal]
                .iter()
                .map(|kp| colmap::Point2D {
                    xy: kp.xy,
                    point3d_id: kp.point.map(|p| p as u64 + 1),
                })
                .collect(),
            None => Vec::new(),
        };
        let id = ordinal as u32 + 1;
        model.images.insert(
            id,
            colmap::Image {
                id,
                qvec: v.camera.pose.qvec,
                tvec: v.camera.pose.tvec,
                camera_id: 1,
                name: format!("{}.png", v.stem),
                points2d,
            },
        );
    }
    if let Some((s, colours)) = sfm {
        for (i, (p, rgb)) in s.points.iter().zip(colours).enumerate() {
            let id = i as u64 + 1;
            model.points3d.insert(
                id,
                colmap::Point3D {
                    id,
                    xyz: p.xyz.to_array(),
                    rgb: *rgb,
                    error: p.error,
                    track: p
                        .track
                        .iter()
                        .map(|&(view, idx)| colmap::TrackElement {
                            image_id: view as u32 + 1,
                            point2d_idx: idx,
                        })
                        .collect(),
                },
            );
        }
    }
    model
}

/// Writes `model` into `dir` as `.bin`, and as `.txt` too when `text`.
pub fn write_colmap(model: &colmap::Model, dir: &Path, text: bool) -> Result<(), ColmapError> {
    colmap::write_binary(model, dir)?;
    if text {
        colmap::write_text(model, dir)?;
    }
    Ok(())
}

/// `gt/points.ply` (positions and normals, metres) and `gt/mesh.ply`.
pub fn write_ground_truth(
    out: &Path,
    points: &[SurfacePoint],
    mesh: &TriMesh,
) -> Result<(), PlyMeshError> {
    let positions: Vec<[f32; 3]> = points
        .iter()
        .map(|p| p.position.as_vec3().to_array())
        .collect();
    let normals: Vec<[f32; 3]> = points
        .iter()
        .map(|p| p.normal.as_vec3().to_array())
        .collect();
    write_ply(
        &out.join("gt/points.ply"),
        &PlyContents {
            comment: "urbangs-synth dense ground truth, metres",
            positions: &positions,
            normals: Some(&normals),
            colors: None,
            triangles: None,
        },
    )?;
    write_ply(
        &out.join("gt/mesh.ply"),
        &PlyContents {
            comment: "urbangs-synth exact scene mesh, metres",
            positions: &mesh.vertices,
            normals: None,
            colors: None,
            triangles: Some(&mesh.triangles),
        },
    )
}

/// The key of `gt/scene.json` that holds the region the geometry is scored
/// in (a `CropVolume`, metres), which the importer carries into the
/// scene's [`crate::scene::GtGeometry::crop`].
pub const EVAL_CROP_KEY: &str = "eval_crop";

/// `gt/scene.json`: the city's frame, conventions, views, SfM statistics,
/// GT sizes, the evaluation crop and the full config.
pub fn write_scene_json(
    out: &Path,
    synth: &Synth,
    sfm: &SfmModel,
    dense: usize,
    mesh: &TriMesh,
) -> Result<(), SynthDatasetError> {
    let b = &synth.scene.bounds;
    let (lo, hi) = synth.scene.layout.footprint();
    let errors: Vec<f64> = sfm.points.iter().map(|p| p.error).collect();
    let mean_error = errors.iter().sum::<f64>() / errors.len().max(1) as f64;
    let mean_track = sfm.points.iter().map(|p| p.track.len()).sum::<usize>() as f64
        / sfm.points.len().max(1) as f64;
    let scene = serde_json::json!({
        "generator": "urbangs-synth",
        "seed": synth.seed,
        "preset": synth.config.preset.name(),
        "metres_per_unit": 1.0,
        "up": [0.0, 0.0, 1.0],
        "ground_z": 0.0,
        "bounds": {"min": b.min.to_array(), "max": b.max.to_array()},
        "city_footprint": {"min": lo.to_array(), "max": hi.to_array()},
        "sample_area": {"min": synth.sample_area().0.to_array(), "max": synth.sample_area().1.to_array()},
        EVAL_CROP_KEY: synth.eval_crop(),
        "conventions": {
            "depth": "z-depth in metres along the camera's optical axis at pixel centres; 0 where the pixel sees the sky",
            "normal": "unit normals in the OpenCV camera frame (x right, y down, z forward) pointing towards the camera; (0,0,0) for sky",
            "prior_depth": "relative inverse depth normalised per view to [0,1] (unknown scale and shift)",
            "prior_normal": "unit camera-frame normals with noise and bias; sky pixels (0,0,-1)",
            "poses": "COLMAP world-to-camera, qvec (w,x,y,z) and tvec",
        },
        "views": synth.views.iter().map(|v| serde_json::json!({
            "stem": v.stem,
            "split": v.split,
            "kind": v.kind,
        })).collect::<Vec<_>>(),
        "sun_dir": synth.scene.lighting.sun_dir,
        "sfm": {
            "points": sfm.points.len(),
            "mean_track_length": mean_track,
            "mean_reprojection_error_px": mean_error,
        },
        "gt": {"dense_points": dense, "mesh_vertices": mesh.vertices.len(), "mesh_triangles": mesh.triangles.len()},
        "config": synth.config,
    });
    let path = out.join("gt/scene.json");
    let text = serde_json::to_string_pretty(&scene).expect("JSON values serialise");
    std::fs::write(&path, text).map_err(io(&path))
}
