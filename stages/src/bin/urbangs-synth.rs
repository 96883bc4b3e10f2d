//! `urbangs-synth`: generates the synthetic city dataset (Mill-19 layout)
//! with exact ground truth.
//!
//! ```text
//! DIR/train/images/*.png  train/sparse/0/{cameras,images,points3D}.bin (+ .txt with --text)
//! DIR/val/images/*.png    val/sparse/0/...   (poses only, no points)
//! DIR/gt/depth/<stem>.npy   z-depth HxW float32, 0 = sky
//! DIR/gt/normal/<stem>.npy  camera-frame normals HxWx3 float32 towards the camera, 0 = sky
//! DIR/gt/points.ply  DIR/gt/mesh.ply  DIR/gt/scene.json
//! DIR/priors/depth/<stem>.npy   relative inverse depth in [0, 1]
//! DIR/priors/normal/<stem>.npy  noisy camera-frame normals
//! DIR/preview/{rgb,depth,normal}.png  one view with colour-mapped GT
//! ```
//! The engine (`urbangs_engine::synth`) computes everything; this binary
//! only converts to the on-disk formats.

use std::fs;
use std::io::{BufWriter, Write};
use std::path::Path;
use std::process::ExitCode;

use anyhow::{Context, anyhow};
use glam::DVec3;
use serde::{Deserialize, Serialize};
use urbangs_artifacts::colmap;
use urbangs_artifacts::npy;
use urbangs_engine::image::{ImageF32, quantise};
use urbangs_engine::synth::gt::{SurfacePoint, TriMesh};
use urbangs_engine::synth::priors::PriorParams;
use urbangs_engine::synth::{Preset, SfmModel, Split, Synth, SynthConfig, View, ViewKind};
use urbangs_stages::{InputDecl, Stage, StageContext, stage_main};

#[derive(clap::Args, Serialize, Deserialize, Clone, Debug)]
struct SynthParams {
    /// City size and rendering preset: tiny (tests), small (default pipeline), city (benchmarks)
    #[arg(long, default_value = "small")]
    preset: String,
    /// Seed of everything random: same seed, byte-identical dataset
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Also write the COLMAP models as .txt next to the .bin files
    #[arg(long, default_value_t = false)]
    text: bool,
    /// Set every monocular-prior degradation to zero (debugging the prior alignment)
    #[arg(long, default_value_t = false)]
    ideal_priors: bool,
    /// Spacing of the dense ground-truth point cloud in metres (default: the preset's)
    #[arg(long)]
    gt_spacing: Option<f64>,
}

struct SynthStage;

impl Stage for SynthStage {
    const NAME: &'static str = "synth";
    const ABOUT: &'static str =
        "Generate the synthetic city dataset (images, COLMAP models, exact GT, simulated priors)";
    const INPUTS: &'static [InputDecl] = &[];
    const OUTPUT_KIND: &'static str = "dataset";
    const OUTPUT_SCHEMA: u32 = 1;
    type Params = SynthParams;

    fn run(ctx: &mut StageContext, params: &SynthParams) -> anyhow::Result<()> {
        let config = config(params)?;
        let pool = ctx.thread_pool()?;
        pool.install(|| generate(ctx, config, params))
    }
}

fn config(params: &SynthParams) -> anyhow::Result<SynthConfig> {
    let preset = Preset::from_name(&params.preset).ok_or_else(|| {
        let names: Vec<_> = Preset::ALL.iter().map(|p| p.name()).collect();
        anyhow!(
            "unknown preset '{}'; choose one of: {}",
            params.preset,
            names.join(", ")
        )
    })?;
    let mut config = SynthConfig::preset(preset);
    if params.ideal_priors {
        config.priors = PriorParams::ideal();
    }
    if let Some(s) = params.gt_spacing {
        if !(s.is_finite() && s >= 0.05) {
            anyhow::bail!("--gt-spacing {s}: must be a spacing in metres of at least 0.05");
        }
        config.gt.point_spacing = s;
    }
    Ok(config)
}

fn split_dir(split: Split) -> &'static str {
    match split {
        Split::Train => "train",
        Split::Val => "val",
    }
}

fn generate(ctx: &StageContext, config: SynthConfig, params: &SynthParams) -> anyhow::Result<()> {
    let out = ctx.out_dir().to_path_buf();
    for d in [
        "train/images",
        "train/sparse/0",
        "val/images",
        "val/sparse/0",
        "gt/depth",
        "gt/normal",
        "priors/depth",
        "priors/normal",
        "preview",
    ] {
        fs::create_dir_all(out.join(d))
            .with_context(|| format!("creating {d} in {}", out.display()))?;
    }
    let synth = Synth::new(config, params.seed);
    ctx.events.info(format!(
        "city of {} primitives, {} views ({} train)",
        synth.scene.shapes.len(),
        synth.views.len(),
        synth.split(Split::Train).len()
    ));
    let sfm = synth.sfm();
    ctx.events
        .info(format!("simulated SfM: {} points", sfm.points.len()));

    let preview = synth
        .views
        .iter()
        .position(|v| v.kind == ViewKind::Orbit)
        .unwrap_or(0);
    let mut colour_sums = vec![DVec3::ZERO; sfm.points.len()];
    let mut train_ordinal = 0;
    let total = synth.views.len() as u64;
    for (i, view) in synth.views.iter().enumerate() {
        let r = synth.render(view);
        let (w, h) = (r.rgb.width, r.rgb.height);
        let stem = &view.stem;
        write_png(
            &out.join(split_dir(view.split))
                .join("images")
                .join(format!("{stem}.png")),
            &r.rgb,
        )?;
        npy::write_f32(&out.join(format!("gt/depth/{stem}.npy")), &[h, w], &r.depth)?;
        npy::write_f32(
            &out.join(format!("gt/normal/{stem}.npy")),
            &[h, w, 3],
            &r.normal,
        )?;
        let (pd, pn) = synth.priors(view, &r);
        npy::write_f32(&out.join(format!("priors/depth/{stem}.npy")), &[h, w], &pd)?;
        npy::write_f32(
            &out.join(format!("priors/normal/{stem}.npy")),
            &[h, w, 3],
            &pn,
        )?;
        if view.split == Split::Train {
            sfm.accumulate_colours(train_ordinal, &r.rgb, &mut colour_sums);
            train_ordinal += 1;
        }
        if i == preview {
            write_previews(&out.join("preview"), &r.rgb, &r.depth, &r.normal)?;
        }
        ctx.events.progress(i as u64 + 1, total, "render", &[]);
    }
    let colours = sfm.colours(&colour_sums);

    let train = colmap_model(&synth.split(Split::Train), Some((&sfm, &colours)));
    let val = colmap_model(&synth.split(Split::Val), None);
    for (name, model) in [("train", &train), ("val", &val)] {
        let dir = out.join(name).join("sparse/0");
        write_colmap(model, &dir, params.text)?;
    }

    let points = synth.dense_points();
    write_points_ply(&out.join("gt/points.ply"), &points)?;
    let mesh = synth.mesh();
    write_mesh_ply(&out.join("gt/mesh.ply"), &mesh)?;
    ctx.events.info(format!(
        "ground truth: {} dense points, {} mesh triangles",
        points.len(),
        mesh.triangles.len()
    ));
    let scene = scene_json(&synth, &sfm, points.len(), &mesh);
    fs::write(
        out.join("gt/scene.json"),
        serde_json::to_string_pretty(&scene)?,
    )?;
    Ok(())
}

fn write_colmap(model: &colmap::Model, dir: &Path, text: bool) -> anyhow::Result<()> {
    colmap::write_binary(model, dir).with_context(|| format!("writing {}", dir.display()))?;
    if text {
        colmap::write_text(model, dir).with_context(|| format!("writing {}", dir.display()))?;
    }
    Ok(())
}

/// COLMAP model of one split: one shared PINHOLE camera (id 1), images
/// numbered from 1 in flight order, and — for the training split — the
/// simulated points with their tracks.
fn colmap_model(views: &[&View], sfm: Option<(&SfmModel, &[[u8; 3]])>) -> colmap::Model {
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

fn write_png_u8(path: &Path, w: usize, h: usize, data: Vec<u8>) -> anyhow::Result<()> {
    let img =
        image::RgbImage::from_raw(w as u32, h as u32, data).expect("buffer matches image size");
    img.save_with_format(path, image::ImageFormat::Png)
        .with_context(|| format!("writing {}", path.display()))
}

fn write_png(path: &Path, img: &ImageF32) -> anyhow::Result<()> {
    write_png_u8(path, img.width, img.height, img.to_u8())
}

/// A perceptual blue–green–yellow ramp for depth previews (near = bright).
fn ramp(t: f64) -> [u8; 3] {
    let stops = [
        [0.05, 0.03, 0.25],
        [0.15, 0.3, 0.6],
        [0.1, 0.6, 0.55],
        [0.55, 0.8, 0.25],
        [0.99, 0.9, 0.15],
    ];
    let x = t.clamp(0.0, 1.0) * (stops.len() - 1) as f64;
    let i = (x.floor() as usize).min(stops.len() - 2);
    let f = x - i as f64;
    [0, 1, 2].map(|c| quantise((stops[i][c] * (1.0 - f) + stops[i + 1][c] * f) as f32))
}

fn write_previews(dir: &Path, rgb: &ImageF32, depth: &[f32], normal: &[f32]) -> anyhow::Result<()> {
    let (w, h) = (rgb.width, rgb.height);
    write_png(&dir.join("rgb.png"), rgb)?;
    // Inverse depth spreads the ramp evenly over near and far structure.
    let inv: Vec<f64> = depth
        .iter()
        .map(|&z| if z > 0.0 { 1.0 / z as f64 } else { 0.0 })
        .collect();
    let (lo, hi) = inv
        .iter()
        .filter(|&&d| d > 0.0)
        .fold((f64::INFINITY, 0.0f64), |(a, b), &d| (a.min(d), b.max(d)));
    let depth_px: Vec<u8> = inv
        .iter()
        .flat_map(|&d| {
            if d > 0.0 {
                ramp((d - lo) / (hi - lo).max(1e-12))
            } else {
                [0, 0, 0]
            }
        })
        .collect();
    write_png_u8(&dir.join("depth.png"), w, h, depth_px)?;
    // Normals as colours: x → red, −y (up) → green, −z (towards camera) → blue.
    let normal_px: Vec<u8> = normal
        .chunks_exact(3)
        .flat_map(|n| {
            if n == [0.0, 0.0, 0.0] {
                [0, 0, 0]
            } else {
                [n[0], -n[1], -n[2]].map(|c| quantise(0.5 + 0.5 * c))
            }
        })
        .collect();
    write_png_u8(&dir.join("normal.png"), w, h, normal_px)
}

fn ply_writer(path: &Path) -> anyhow::Result<BufWriter<fs::File>> {
    let f = fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    Ok(BufWriter::new(f))
}

/// Binary little-endian PLY with float positions and normals.
fn write_points_ply(path: &Path, points: &[SurfacePoint]) -> anyhow::Result<()> {
    let mut w = ply_writer(path)?;
    write!(
        w,
        "ply\nformat binary_little_endian 1.0\ncomment urbangs-synth dense ground truth, metres\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty float nx\nproperty float ny\nproperty float nz\nend_header\n",
        points.len()
    )?;
    for p in points {
        for v in p
            .position
            .as_vec3()
            .to_array()
            .into_iter()
            .chain(p.normal.as_vec3().to_array())
        {
            w.write_all(&v.to_le_bytes())?;
        }
    }
    w.flush()
        .with_context(|| format!("writing {}", path.display()))
}

fn write_mesh_ply(path: &Path, mesh: &TriMesh) -> anyhow::Result<()> {
    let mut w = ply_writer(path)?;
    write!(
        w,
        "ply\nformat binary_little_endian 1.0\ncomment urbangs-synth exact scene mesh, metres\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
        mesh.vertices.len(),
        mesh.triangles.len()
    )?;
    for v in &mesh.vertices {
        for c in v {
            w.write_all(&c.to_le_bytes())?;
        }
    }
    for t in &mesh.triangles {
        w.write_all(&[3u8])?;
        for &i in t {
            w.write_all(&(i as i32).to_le_bytes())?;
        }
    }
    w.flush()
        .with_context(|| format!("writing {}", path.display()))
}

fn scene_json(synth: &Synth, sfm: &SfmModel, dense: usize, mesh: &TriMesh) -> serde_json::Value {
    let b = &synth.scene.bounds;
    let (lo, hi) = synth.scene.layout.footprint();
    let errors: Vec<f64> = sfm.points.iter().map(|p| p.error).collect();
    let mean_error = errors.iter().sum::<f64>() / errors.len().max(1) as f64;
    let mean_track = sfm.points.iter().map(|p| p.track.len()).sum::<usize>() as f64
        / sfm.points.len().max(1) as f64;
    serde_json::json!({
        "generator": "urbangs-synth",
        "seed": synth.seed,
        "preset": synth.config.preset.name(),
        "metres_per_unit": 1.0,
        "up": [0.0, 0.0, 1.0],
        "ground_z": 0.0,
        "bounds": {"min": b.min.to_array(), "max": b.max.to_array()},
        "city_footprint": {"min": lo.to_array(), "max": hi.to_array()},
        "sample_area": {"min": synth.sample_area().0.to_array(), "max": synth.sample_area().1.to_array()},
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
    })
}

fn main() -> ExitCode {
    stage_main::<SynthStage>()
}
