//! Building a `scene` artifact from a dataset: find the layout, read and
//! check the COLMAP model(s), split, undistort and resize the images once,
//! and store the points and per-view correspondences.
//!
//! Everything that can be checked without decoding images (model
//! consistency, missing files, image sizes) is checked before the first
//! image is written, so bad input fails fast and names what to fix.
//! Resizing happens before undistortion (the lens acts on normalised
//! coordinates, so only `fx, fy, cx, cy` scale), which keeps the remap at
//! the stored resolution instead of the 5000-px original.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use image::imageops::FilterType;
use image::{GrayImage, ImageEncoder, RgbImage};
use rayon::prelude::*;
use urbangs_engine::camera::{Camera, Intrinsics, Pose};
use urbangs_engine::metrics::geometry::CropVolume;
use urbangs_engine::undistort::{DistortedCamera, Distortion, remap_bilinear};

use super::bounds::{ground_and_up, scene_bounds};
use super::dataset::{
    DatasetKind, GtSource, Layout, LayoutOptions, SplitRule, first_few, read_transform,
    resolve_layout,
};
use super::{
    Correspondences, DatasetInfo, GtGeometry, Scene, SceneError, SceneInfo, SceneSource,
    SparsePoints, Split, View, to_f32,
};
use crate::colmap::select::select_model;
use crate::colmap::{self, CameraModel, Model, read_model};
use crate::synth_dataset::EVAL_CROP_KEY;

/// How images are resized (3DGS' / CityGaussian's `resolution` option).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Resolution {
    /// Downscale images wider than this many pixels to it (3DGS' `-1`: 1600).
    MaxWidth(u32),
    /// Divide both sides by a factor (`4`, `3.4175`), rounding `round(W/f)`.
    Factor(f64),
    /// Scale to this width (height keeps the aspect ratio).
    Width(u32),
}

impl Resolution {
    /// From the stage parameters: `resolution` (-1 or a factor > 0) and an
    /// optional target width, which wins.
    pub fn from_params(resolution: f64, width: Option<u32>) -> Result<Resolution, SceneError> {
        match width {
            Some(0) => Err(SceneError::Invalid("width must be positive".into())),
            Some(w) => Ok(Resolution::Width(w)),
            None if resolution == -1.0 => Ok(Resolution::MaxWidth(1600)),
            None if resolution.is_finite() && resolution > 0.0 => {
                Ok(Resolution::Factor(resolution))
            }
            None => Err(SceneError::Invalid(format!(
                "resolution must be -1 (at most 1600 px wide) or a downscale factor > 0, got {resolution}"
            ))),
        }
    }

    /// Stored size for an image of `w × h`.
    pub fn apply(self, w: u32, h: u32) -> (u32, u32) {
        let s = match self {
            Resolution::MaxWidth(m) if w > m => m as f64 / w as f64,
            Resolution::MaxWidth(_) => 1.0,
            Resolution::Factor(f) => 1.0 / f,
            Resolution::Width(t) => t as f64 / w as f64,
        };
        let r = |v: u32| ((v as f64 * s).round() as u32).max(1);
        (r(w), r(h))
    }
}

#[derive(Clone, Debug)]
pub struct ImportOptions {
    pub kind: DatasetKind,
    pub layout: LayoutOptions,
    /// `None`: the kind's default (LLFF every 8th; Mill-19 style: `val/`).
    pub split: Option<SplitRule>,
    pub resolution: Resolution,
    /// Masks folder (same image names; any image format; white = keep).
    pub masks: Option<PathBuf>,
}

/// The pinhole camera of a COLMAP camera, or why it has none.
pub fn distorted_camera(cam: &colmap::Camera) -> Result<DistortedCamera, SceneError> {
    let p = &cam.params;
    let d = |k1, k2, p1, p2| Distortion { k1, k2, p1, p2 };
    let (fx, fy, cx, cy, distortion) = match cam.model {
        CameraModel::SimplePinhole => (p[0], p[0], p[1], p[2], Distortion::default()),
        CameraModel::Pinhole => (p[0], p[1], p[2], p[3], Distortion::default()),
        CameraModel::SimpleRadial => (p[0], p[0], p[1], p[2], d(p[3], 0.0, 0.0, 0.0)),
        CameraModel::Radial => (p[0], p[0], p[1], p[2], d(p[3], p[4], 0.0, 0.0)),
        CameraModel::Opencv => (p[0], p[1], p[2], p[3], d(p[4], p[5], p[6], p[7])),
        other => {
            return Err(SceneError::Invalid(format!(
                "camera {} uses the {} model, which the importer does not undistort; run \
                 `colmap image_undistorter --image_path IMAGES --input_path SPARSE --output_path OUT` first \
                 and import OUT (its cameras are PINHOLE)",
                cam.id,
                other.name()
            )));
        }
    };
    let ok = p.iter().all(|v| v.is_finite()) && fx > 0.0 && fy > 0.0;
    if !ok
        || cam.width == 0
        || cam.height == 0
        || cam.width > u32::MAX as u64
        || cam.height > u32::MAX as u64
    {
        return Err(SceneError::Invalid(format!(
            "camera {} ({} {}x{}, params {:?}) is invalid: sizes must be positive and params finite with positive focal length",
            cam.id,
            cam.model.name(),
            cam.width,
            cam.height,
            p
        )));
    }
    Ok(DistortedCamera {
        width: cam.width as u32,
        height: cam.height as u32,
        fx,
        fy,
        cx,
        cy,
        distortion,
    })
}

/// A unit quaternion from a stored one: normalised with a warning when off,
/// refused when not finite or zero.
fn checked_quat(
    q: [f64; 4],
    what: &str,
    warnings: &mut Vec<String>,
) -> Result<[f64; 4], SceneError> {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !n.is_finite() {
        return Err(SceneError::Invalid(format!(
            "{what} has a non-finite quaternion {q:?}"
        )));
    }
    if n < 1e-8 {
        return Err(SceneError::Invalid(format!(
            "{what} has a zero quaternion {q:?}; its rotation is undefined"
        )));
    }
    if (n - 1.0).abs() > 1e-6 {
        warnings.push(format!("{what}: quaternion had norm {n:.6}, normalised"));
    }
    Ok(q.map(|v| v / n))
}

/// One model of the layout, read and checked.
struct LoadedPart {
    model: Model,
    model_file: PathBuf,
    images_dir: PathBuf,
    split: Option<Split>,
}

fn load_part(
    part: &super::dataset::Part,
    notes: &mut Vec<String>,
) -> Result<LoadedPart, SceneError> {
    let choice = select_model(&part.sparse)?;
    notes.push(format!("model {}: {}", choice.dir.display(), choice.reason));
    let model = read_model(&choice.dir)?;
    let model_file = choice
        .dir
        .join(format!("images.{}", choice.format.extension()));
    if model.images.is_empty() {
        return Err(SceneError::file(
            &model_file,
            "the model has zero registered images; nothing to import (did COLMAP's mapper fail?)",
        ));
    }
    for im in model.images.values() {
        if !model.cameras.contains_key(&im.camera_id) {
            return Err(SceneError::file(
                &model_file,
                format!(
                    "image {} '{}' uses camera {}, which cameras.{} does not define",
                    im.id,
                    im.name,
                    im.camera_id,
                    choice.format.extension()
                ),
            ));
        }
        if !im.tvec.iter().all(|v| v.is_finite()) {
            return Err(SceneError::file(
                &model_file,
                format!(
                    "image {} '{}' has a non-finite translation {:?}",
                    im.id, im.name, im.tvec
                ),
            ));
        }
    }
    Ok(LoadedPart {
        model,
        model_file,
        images_dir: part.images.clone(),
        split: part.split,
    })
}

/// Per (part, camera, source size): the lens at the source size, its
/// undistorted pinhole at full size, and the stored pinhole.
#[derive(Clone, Copy)]
struct CameraPlan {
    /// The COLMAP camera at its own size (keypoints are in its pixels).
    model_cam: DistortedCamera,
    stored: Intrinsics,
    /// Stored size over the full-resolution undistorted size.
    scale: f64,
}

/// A view still to be written.
struct Pending {
    part: usize,
    image_id: u32,
    path: PathBuf,
    mask: Option<PathBuf>,
    plan: CameraPlan,
    source_size: [u32; 2],
}

fn find_mask(masks: &Path, name: &str) -> Option<PathBuf> {
    let direct = masks.join(name);
    if direct.is_file() {
        return Some(direct);
    }
    let stem = Path::new(name).with_extension("");
    ["png", "jpg", "jpeg", "PNG", "JPG"]
        .iter()
        .map(|ext| masks.join(stem.with_extension(ext)))
        .find(|p| p.is_file())
}

fn check_size(
    path: &Path,
    cam: &colmap::Camera,
    size: (u32, u32),
    warnings: &mut Vec<String>,
) -> Result<(), SceneError> {
    let (w, h) = size;
    if (w as u64, h as u64) == (cam.width, cam.height) {
        return Ok(());
    }
    // Same aspect ratio up to the rounding of a downscaled copy.
    let expect_h = cam.height as f64 * w as f64 / cam.width as f64;
    if (expect_h - h as f64).abs() <= 1.0 {
        warnings.push(format!(
            "{}: image is {w}x{h}, camera {} is {}x{}; intrinsics rescaled to the image",
            path.display(),
            cam.id,
            cam.width,
            cam.height
        ));
        Ok(())
    } else {
        Err(SceneError::file(
            path,
            format!(
                "image is {w}x{h} but camera {} is {}x{} with a different aspect ratio; \
                 the images do not belong to this model (or were cropped)",
                cam.id, cam.width, cam.height
            ),
        ))
    }
}

/// Writes an 8-bit PNG (fast compression: these are read far more often
/// than written, and PNG decode speed barely depends on the level).
fn write_png(
    path: &Path,
    bytes: &[u8],
    w: u32,
    h: u32,
    color: image::ExtendedColorType,
) -> Result<(), SceneError> {
    let file = std::fs::File::create(path).map_err(|e| SceneError::io(path, e))?;
    image::codecs::png::PngEncoder::new(std::io::BufWriter::new(file))
        .write_image(bytes, w, h, color)
        .map_err(|e| SceneError::file(path, format!("cannot write PNG: {e}")))
}

fn decode(path: &Path) -> Result<image::DynamicImage, SceneError> {
    image::ImageReader::open(path)
        .map_err(|e| SceneError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| SceneError::io(path, e))?
        .decode()
        .map_err(|e| SceneError::file(path, format!("cannot decode image: {e}")))
}

/// Resizes an 8-bit image with 1 (grey) or 3 (RGB) channels.
fn resize(bytes: Vec<u8>, (w, h): (u32, u32), c: usize, (nw, nh): (u32, u32)) -> Vec<u8> {
    if (w, h) == (nw, nh) {
        return bytes;
    }
    let f = FilterType::Triangle;
    match c {
        1 => {
            let img = GrayImage::from_raw(w, h, bytes).expect("buffer matches its size");
            image::imageops::resize(&img, nw, nh, f).into_raw()
        }
        _ => {
            let img = RgbImage::from_raw(w, h, bytes).expect("buffer matches its size");
            image::imageops::resize(&img, nw, nh, f).into_raw()
        }
    }
}

/// Resizes then undistorts an 8-bit image with `c` channels into the
/// stored camera of `plan`.
fn resample(bytes: Vec<u8>, w: u32, h: u32, c: usize, plan: &CameraPlan) -> Vec<u8> {
    let st = plan.stored;
    if plan.model_cam.distortion.is_identity() {
        // Pinhole: a plain resize gives exactly the stored camera.
        return resize(bytes, (w, h), c, (st.width, st.height));
    }
    // Pre-shrink by the stored scale (the triangle filter widens with the
    // factor, so this averages like an area filter), then remap.
    let (bytes, w, h) = if plan.scale < 1.0 {
        let r = |v: u32| ((v as f64 * plan.scale).round() as u32).clamp(1, v);
        let (pw, ph) = (r(w), r(h));
        (resize(bytes, (w, h), c, (pw, ph)), pw, ph)
    } else {
        (bytes, w, h)
    };
    let src = to_f32(w, h, c, &bytes);
    remap_bilinear(&src, &plan.model_cam, &st).to_u8()
}

/// Hard-links `src` to `dst` where the filesystem allows, else copies.
fn link_or_copy(src: &Path, dst: &Path) -> Result<(), SceneError> {
    if let Some(parent) = dst.parent() {
        std::fs::create_dir_all(parent).map_err(|e| SceneError::io(parent, e))?;
    }
    if std::fs::hard_link(src, dst).is_ok() {
        return Ok(());
    }
    std::fs::copy(src, dst)
        .map(|_| ())
        .map_err(|e| SceneError::io(src, e))
}

fn copy_tree(src: &Path, dst: &Path) -> Result<(), SceneError> {
    for entry in std::fs::read_dir(src).map_err(|e| SceneError::io(src, e))? {
        let entry = entry.map_err(|e| SceneError::io(src, e))?;
        let p = entry.path();
        let target = dst.join(entry.file_name());
        if p.is_dir() {
            copy_tree(&p, &target)?;
        } else if p.is_file() {
            link_or_copy(&p, &target)?;
        }
    }
    Ok(())
}

const IDENTITY: [[f64; 4]; 4] = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

fn carry_gt(gt: &GtSource, out: &Path, views: &mut [View]) -> Result<GtGeometry, SceneError> {
    match gt {
        GtSource::Lidar { ply, transform } => {
            link_or_copy(ply, &out.join("gt/lidar.ply"))?;
            let transform = match transform {
                Some(t) => {
                    link_or_copy(t, &out.join("gt/transform.txt"))?;
                    read_transform(t)?
                }
                None => IDENTITY,
            };
            Ok(GtGeometry {
                source: "lidar".into(),
                points: Some("gt/lidar.ply".into()),
                mesh: None,
                meta: None,
                transform,
                crop: None,
            })
        }
        GtSource::Synthetic { dir } => {
            copy_tree(dir, &out.join("gt"))?;
            let rel = |f: &str| out.join("gt").join(f).is_file().then(|| format!("gt/{f}"));
            for v in views.iter_mut() {
                let stem = v.stem().to_owned();
                v.gt_depth = rel(&format!("depth/{stem}.npy"));
                v.gt_normal = rel(&format!("normal/{stem}.npy"));
            }
            let meta = rel("scene.json");
            let crop = match &meta {
                Some(m) => synthetic_eval_crop(&out.join(m))?,
                None => None,
            };
            Ok(GtGeometry {
                source: "synthetic".into(),
                points: rel("points.ply"),
                mesh: rel("mesh.ply"),
                meta,
                transform: IDENTITY,
                crop,
            })
        }
    }
}

/// The evaluation crop the synthetic generator wrote into `gt/scene.json`
/// (absent in datasets made before it did); the GT frame is the scene's.
fn synthetic_eval_crop(path: &Path) -> Result<Option<CropVolume>, SceneError> {
    let text = std::fs::read_to_string(path).map_err(|e| SceneError::io(path, e))?;
    let meta: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| SceneError::file(path, format!("not valid JSON: {e}")))?;
    let Some(crop) = meta.get(EVAL_CROP_KEY) else {
        return Ok(None);
    };
    let crop: CropVolume = serde_json::from_value(crop.clone())
        .map_err(|e| SceneError::file(path, format!("'{EVAL_CROP_KEY}': {e}")))?;
    crop.validate()
        .map_err(|e| SceneError::file(path, format!("'{EVAL_CROP_KEY}': {e}")))?;
    Ok(Some(crop))
}

/// COLMAP point id → index into the scene's points. Ids are usually
/// dense, so a table is the common case (millions of lookups); sparse ids
/// fall back to binary search over the sorted pairs.
enum IdIndex {
    Dense(Vec<u32>),
    Sorted(Vec<(u64, u32)>),
}

impl IdIndex {
    /// `pairs` sorted by id (they come from a `BTreeMap`).
    fn new(pairs: Vec<(u64, u32)>) -> IdIndex {
        let max = pairs.last().map_or(0, |p| p.0);
        if max <= 4 * pairs.len() as u64 + 1024 {
            let mut table = vec![u32::MAX; max as usize + 1];
            for (id, i) in pairs {
                table[id as usize] = i;
            }
            IdIndex::Dense(table)
        } else {
            IdIndex::Sorted(pairs)
        }
    }

    fn get(&self, id: u64) -> Option<u32> {
        match self {
            IdIndex::Dense(t) => t.get(id as usize).copied().filter(|&i| i != u32::MAX),
            IdIndex::Sorted(p) => p.binary_search_by_key(&id, |e| e.0).ok().map(|k| p[k].1),
        }
    }
}

/// What an import produced besides the files.
pub struct ImportSummary {
    pub info: SceneInfo,
    /// Decisions worth a log line (which model folder, how many views).
    pub notes: Vec<String>,
}

/// Imports the dataset at `root` into the (existing, empty) directory
/// `out`. `progress(done, total)` is called as images are written.
pub fn import_scene(
    root: &Path,
    opts: &ImportOptions,
    out: &Path,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<ImportSummary, SceneError> {
    let layout: Layout = resolve_layout(opts.kind, root, &opts.layout)?;
    let mut notes = Vec::new();
    let mut warnings = Vec::new();
    let parts: Vec<LoadedPart> = layout
        .parts
        .iter()
        .map(|p| load_part(p, &mut notes))
        .collect::<Result<_, _>>()?;
    let rule = split_rule(opts, &layout)?;
    let order = view_order(&parts)?;
    let splits = assign_splits(&parts, &order, rule.as_ref())?;
    check_images_exist(&parts, &order)?;
    let pending = plan_views(&parts, &order, opts, &mut warnings)?;
    let mut views = posed_views(&parts, &pending, &splits, &mut warnings)?;
    let (points, index) = training_points(&parts, &mut warnings);
    let obs = correspondences(&parts, &pending, &index, &mut warnings);
    write_images(out, opts, &pending, &views, progress)?;

    let gt = match &layout.gt {
        Some(g) => Some(carry_gt(g, out, &mut views)?),
        None => None,
    };
    let poses: Vec<Pose> = views.iter().map(|v| v.camera.pose).collect();
    let bounds = scene_bounds(&poses, &points.xyz);
    let (up, ground) = ground_and_up(&points.xyz, &poses, &bounds);
    let n_test = views.iter().filter(|v| v.split == Split::Test).count();
    notes.push(format!(
        "{} views ({} train, {n_test} test), {} points, {} observations",
        views.len(),
        views.len() - n_test,
        points.len(),
        obs.len()
    ));
    let root_abs = std::path::absolute(root).unwrap_or_else(|_| root.to_owned());
    let relative = |s: &str| s.replace(&format!("{}/", root_abs.display()), "");
    let info = SceneInfo {
        dataset: DatasetInfo {
            kind: opts.kind.name().into(),
            label: dataset_label(&root_abs),
            models: notes
                .iter()
                .filter(|n| n.starts_with("model "))
                .map(|n| relative(n))
                .collect(),
            priors_dir: layout.priors.as_deref().map(|p| {
                let p = std::path::absolute(p).unwrap_or_else(|_| p.to_owned());
                p.strip_prefix(&root_abs)
                    .unwrap_or(&p)
                    .display()
                    .to_string()
            }),
        },
        num_points: points.len(),
        num_observations: obs.len(),
        views,
        bounds,
        up: up.to_array(),
        ground,
        gt,
        warnings: warnings.iter().map(|w| relative(w)).collect(),
    };
    let scene = Scene {
        dir: out.to_owned(),
        info,
        source: Some(SceneSource { root: root_abs }),
        points,
        obs,
    };
    scene.write(out)?;
    Ok(ImportSummary {
        info: scene.info,
        notes,
    })
}

/// The rule that splits the views, or `None` when the layout's parts say
/// (Mill-19's `val/`), in which case a split parameter is refused.
fn split_rule(opts: &ImportOptions, layout: &Layout) -> Result<Option<SplitRule>, SceneError> {
    match (&opts.split, layout.parts.iter().any(|p| p.split.is_some())) {
        (None, true) => Ok(None),
        (None, false) => Ok(Some(SplitRule::Llff { hold: 8 })),
        (Some(_), true) => Err(SceneError::Invalid(format!(
            "a '{}' dataset takes its test split from val/; remove the split parameter",
            opts.kind.name()
        ))),
        (Some(r), false) => Ok(Some(r.clone())),
    }
}

/// The views as (part, image id) in name order, which is the view order of
/// the artifact; image names must be unique across parts.
fn view_order(parts: &[LoadedPart]) -> Result<Vec<(usize, u32)>, SceneError> {
    let mut by_name: BTreeMap<&str, (usize, u32)> = BTreeMap::new();
    let mut duplicates = Vec::new();
    for (pi, part) in parts.iter().enumerate() {
        for im in part.model.images.values() {
            if let Some((opi, oid)) = by_name.insert(&im.name, (pi, im.id)) {
                duplicates.push(format!(
                    "'{}' (image ids {oid} in {} and {} in {})",
                    im.name,
                    parts[opi].model_file.display(),
                    im.id,
                    part.model_file.display()
                ));
            }
        }
    }
    if !duplicates.is_empty() {
        return Err(SceneError::Invalid(format!(
            "{} duplicate image name(s): {}; every view needs its own image",
            duplicates.len(),
            first_few(&duplicates)
        )));
    }
    Ok(by_name.values().copied().collect())
}

/// Each view's split: by `rule`, and a part's own split where it has one.
fn assign_splits(
    parts: &[LoadedPart],
    order: &[(usize, u32)],
    rule: Option<&SplitRule>,
) -> Result<Vec<Split>, SceneError> {
    let mut splits = vec![Split::Train; order.len()];
    if let Some(rule) = rule {
        let keyed: Vec<(u32, &str)> = order
            .iter()
            .map(|&(p, id)| (id, parts[p].model.images[&id].name.as_str()))
            .collect();
        splits = rule.assign(&keyed)?;
    }
    for (k, &(p, _)) in order.iter().enumerate() {
        if let Some(s) = parts[p].split {
            splits[k] = s;
        }
    }
    Ok(splits)
}

/// Every image the models list is on disk; all missing ones are reported
/// at once.
fn check_images_exist(parts: &[LoadedPart], order: &[(usize, u32)]) -> Result<(), SceneError> {
    let mut missing = Vec::new();
    for &(p, id) in order {
        let name = &parts[p].model.images[&id].name;
        if !parts[p].images_dir.join(name).is_file() {
            missing.push(name.clone());
        }
    }
    if missing.is_empty() {
        return Ok(());
    }
    let dirs: HashSet<String> = order
        .iter()
        .map(|&(p, _)| parts[p].images_dir.display().to_string())
        .collect();
    let mut dirs: Vec<String> = dirs.into_iter().collect();
    dirs.sort();
    Err(SceneError::Invalid(format!(
        "{} of {} images listed in the model are missing from {}: {}",
        missing.len(),
        order.len(),
        dirs.join(", "),
        first_few(&missing)
    )))
}

/// Per view, its source image and mask and the camera plan it is stored
/// with: one plan per (part, camera, source size).
fn plan_views(
    parts: &[LoadedPart],
    order: &[(usize, u32)],
    opts: &ImportOptions,
    warnings: &mut Vec<String>,
) -> Result<Vec<Pending>, SceneError> {
    let mut plans: HashMap<(usize, u32, u32, u32), CameraPlan> = HashMap::new();
    let mut pending = Vec::with_capacity(order.len());
    let mut masks_missing = 0usize;
    for &(p, id) in order {
        let im = &parts[p].model.images[&id];
        let cam = &parts[p].model.cameras[&im.camera_id];
        let path = parts[p].images_dir.join(&im.name);
        let (w, h) = image::image_dimensions(&path)
            .map_err(|e| SceneError::file(&path, format!("cannot read the image size: {e}")))?;
        check_size(&path, cam, (w, h), warnings)?;
        let key = (p, cam.id, w, h);
        let plan = match plans.get(&key) {
            Some(plan) => *plan,
            None => {
                let plan = camera_plan(cam, (w, h), opts.resolution, &parts[p].model_file)?;
                plans.insert(key, plan);
                plan
            }
        };
        let mask = match &opts.masks {
            Some(dir) => {
                let m = find_mask(dir, &im.name);
                masks_missing += m.is_none() as usize;
                m
            }
            None => None,
        };
        pending.push(Pending {
            part: p,
            image_id: id,
            path,
            mask,
            plan,
            source_size: [w, h],
        });
    }
    if let Some(dir) = &opts.masks {
        if masks_missing == order.len() {
            return Err(SceneError::file(
                dir,
                "no mask matches any image name; masks must have the image's name (any extension)",
            ));
        }
        if masks_missing > 0 {
            warnings.push(format!(
                "{masks_missing} of {} views have no mask in {}; they are used whole",
                order.len(),
                dir.display()
            ));
        }
    }
    Ok(pending)
}

/// The lens of `cam` and the pinhole a `w × h` image of it is stored with.
fn camera_plan(
    cam: &colmap::Camera,
    (w, h): (u32, u32),
    resolution: Resolution,
    model_file: &Path,
) -> Result<CameraPlan, SceneError> {
    let model_cam = distorted_camera(cam)?;
    let full = model_cam
        .rescaled(w, h)
        .undistorted_intrinsics()
        .map_err(|e| {
            SceneError::Invalid(format!(
                "camera {} of {}: {e}",
                cam.id,
                model_file.display()
            ))
        })?;
    let (sw, sh) = resolution.apply(full.width, full.height);
    Ok(CameraPlan {
        model_cam,
        stored: full.rescaled(sw, sh),
        scale: sw as f64 / full.width as f64,
    })
}

/// The views of the artifact: name, split, stored camera and pose.
fn posed_views(
    parts: &[LoadedPart],
    pending: &[Pending],
    splits: &[Split],
    warnings: &mut Vec<String>,
) -> Result<Vec<View>, SceneError> {
    let mut views = Vec::with_capacity(pending.len());
    for (k, pend) in pending.iter().enumerate() {
        let im = &parts[pend.part].model.images[&pend.image_id];
        let what = format!(
            "{}: image {} '{}'",
            parts[pend.part].model_file.display(),
            im.id,
            im.name
        );
        let qvec = checked_quat(im.qvec, &what, warnings)?;
        views.push(View {
            name: im.name.clone(),
            colmap_id: im.id,
            split: splits[k],
            camera: Camera {
                intrinsics: pend.plan.stored,
                pose: Pose {
                    qvec,
                    tvec: im.tvec,
                },
            },
            image: format!("images/{k:05}.png"),
            mask: pend.mask.as_ref().map(|_| format!("masks/{k:05}.png")),
            source_size: pend.source_size,
            gt_depth: None,
            gt_normal: None,
        });
    }
    Ok(views)
}

/// The points of the parts that are not test-only (Mill-19's val model has
/// its own points, which must not leak into training), and per part the
/// index from COLMAP point id to scene point.
fn training_points(
    parts: &[LoadedPart],
    warnings: &mut Vec<String>,
) -> (SparsePoints, Vec<IdIndex>) {
    let mut points = SparsePoints::default();
    let mut index: Vec<IdIndex> = Vec::with_capacity(parts.len());
    let mut dropped_points = 0usize;
    for part in parts {
        let mut ids = Vec::new();
        let used = if part.split == Some(Split::Test) {
            None
        } else {
            ids.reserve(part.model.points3d.len());
            Some(part.model.points3d.values())
        };
        for pt in used.into_iter().flatten() {
            if !pt.xyz.iter().all(|v| v.is_finite()) {
                dropped_points += 1;
                continue;
            }
            ids.push((pt.id, points.len() as u32));
            points.xyz.push(pt.xyz.map(|v| v as f32));
            points.rgb.push(pt.rgb);
            points.error.push(pt.error as f32);
            points.track_len.push(pt.track.len() as u32);
        }
        index.push(IdIndex::new(ids));
    }
    if dropped_points > 0 {
        warnings.push(format!(
            "{dropped_points} points with non-finite coordinates dropped"
        ));
    }
    if points.is_empty() {
        warnings.push(
            "the model has no 3D points; training will start from a random initialisation".into(),
        );
    }
    (points, index)
}

/// Each view's keypoints with a 3D point, in the stored (undistorted,
/// resized) pixels.
fn correspondences(
    parts: &[LoadedPart],
    pending: &[Pending],
    index: &[IdIndex],
    warnings: &mut Vec<String>,
) -> Correspondences {
    let mut obs = Correspondences {
        offsets: Vec::with_capacity(pending.len() + 1),
        ..Default::default()
    };
    obs.offsets.push(0);
    let (mut dangling, mut unprojectable) = (0usize, 0usize);
    for pend in pending {
        let im = &parts[pend.part].model.images[&pend.image_id];
        let st = &pend.plan.stored;
        for kp in &im.points2d {
            let Some(pid) = kp.point3d_id else { continue };
            let Some(idx) = index[pend.part].get(pid) else {
                if parts[pend.part].split != Some(Split::Test) {
                    dangling += 1;
                }
                continue;
            };
            match pend.plan.model_cam.normalised(kp.xy) {
                Some([u, v]) => {
                    obs.point.push(idx);
                    obs.xy
                        .push([(st.fx * u + st.cx) as f32, (st.fy * v + st.cy) as f32]);
                }
                None => unprojectable += 1,
            }
        }
        obs.offsets.push(obs.point.len() as u64);
    }
    if dangling > 0 {
        warnings.push(format!(
            "{dangling} keypoints reference 3D points missing from points3D; ignored"
        ));
    }
    if unprojectable > 0 {
        warnings.push(format!(
            "{unprojectable} keypoints could not be undistorted; ignored"
        ));
    }
    obs
}

/// Writes every view's image (and mask) resampled into its stored camera,
/// in parallel.
fn write_images(
    out: &Path,
    opts: &ImportOptions,
    pending: &[Pending],
    views: &[View],
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(), SceneError> {
    std::fs::create_dir_all(out.join("images")).map_err(|e| SceneError::io(out, e))?;
    if opts.masks.is_some() {
        std::fs::create_dir_all(out.join("masks")).map_err(|e| SceneError::io(out, e))?;
    }
    let done = AtomicU64::new(0);
    let total = pending.len() as u64;
    pending.par_iter().zip(views.par_iter()).try_for_each(
        |(pend, view)| -> Result<(), SceneError> {
            let st = pend.plan.stored;
            let img = decode(&pend.path)?.into_rgb8();
            let (w, h) = img.dimensions();
            let rgb = resample(img.into_raw(), w, h, 3, &pend.plan);
            write_png(
                &out.join(&view.image),
                &rgb,
                st.width,
                st.height,
                image::ExtendedColorType::Rgb8,
            )?;
            if let (Some(src), Some(rel)) = (&pend.mask, &view.mask) {
                let m = decode(src)?.into_luma8();
                if m.dimensions() != (w, h) {
                    return Err(SceneError::file(
                        src,
                        format!("mask is {}x{}, its image is {w}x{h}", m.width(), m.height()),
                    ));
                }
                let grey = resample(m.into_raw(), w, h, 1, &pend.plan);
                write_png(
                    &out.join(rel),
                    &grey,
                    st.width,
                    st.height,
                    image::ExtendedColorType::L8,
                )?;
            }
            progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
            Ok(())
        },
    )
}

/// What the dataset is, for people. A dataset another stage produced (the
/// synthetic city) lives in a content-addressed folder whose name is a hash,
/// so it is named by its producer and params; a user's dataset by its folder.
fn dataset_label(root: &Path) -> String {
    if let Ok(m) = crate::manifest::Manifest::read(root) {
        let preset = m.params.get("preset").and_then(|v| v.as_str());
        let seed = m.params.get("seed").and_then(|v| v.as_u64());
        return match (preset, seed) {
            (Some(preset), Some(seed)) => {
                format!("{} preset {preset}, seed {seed}", m.producer.stage)
            }
            (Some(preset), None) => format!("{} preset {preset}", m.producer.stage),
            _ => format!("{} output", m.producer.stage),
        };
    }
    root.file_name().map_or_else(
        || root.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn id_index_finds_dense_and_sparse_ids() {
        let dense = IdIndex::new(vec![(1, 0), (2, 1), (5, 2)]);
        assert!(matches!(dense, IdIndex::Dense(_)));
        let sparse = IdIndex::new(vec![(3, 0), (1 << 40, 1), (u64::MAX - 1, 2)]);
        assert!(matches!(sparse, IdIndex::Sorted(_)));
        for (idx, hits, misses) in [
            (&dense, vec![(1, 0), (5, 2)], vec![0, 3, 6, u64::MAX]),
            (
                &sparse,
                vec![(3, 0), (1 << 40, 1), (u64::MAX - 1, 2)],
                vec![0, 4, u64::MAX],
            ),
        ] {
            for (id, i) in hits {
                assert_eq!(idx.get(id), Some(i));
            }
            for id in misses {
                assert_eq!(idx.get(id), None);
            }
        }
    }

    #[test]
    fn resolution_rules_round_like_3dgs() {
        assert_eq!(Resolution::MaxWidth(1600).apply(5472, 3648), (1600, 1067));
        assert_eq!(Resolution::MaxWidth(1600).apply(1296, 1936), (1296, 1936));
        assert_eq!(Resolution::Factor(3.4175).apply(5472, 3648), (1601, 1067));
        assert_eq!(Resolution::Width(800).apply(1296, 1936), (800, 1195));
        assert!(Resolution::from_params(0.0, None).is_err());
        assert!(Resolution::from_params(-2.0, None).is_err());
        assert_eq!(
            Resolution::from_params(-1.0, Some(640)).unwrap(),
            Resolution::Width(640)
        );
    }
}
