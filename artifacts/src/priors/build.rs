//! Building a `priors` artifact from a scene and folders of prior maps: the
//! I/O around `urbangs_engine::priors` (find each view's files by stem,
//! read, fit, reject outlier views, write).
//!
//! Two passes keep memory bounded by a few maps at a time on scenes with
//! thousands of views: the first reads each depth prior only to fit its
//! scale and shift at the SfM keypoints, then outlier views are rejected
//! against the median scale of all views, then the second pass re-reads the
//! kept priors, writes the aligned depth and converts the normals.

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use urbangs_engine::priors::align::{AlignParams, DropReason, ViewFit, fit_view, scale_outliers};
use urbangs_engine::priors::convention::{DepthKind, NormalFrame, NormalOrientation};
use urbangs_engine::priors::view::{
    AspectMismatch, Samples, aligned_depth, median_relative_error, prepare_normals,
    sample_correspondences,
};

use super::{Alignment, DroppedView, PriorsError, PriorsWriter, ViewRecord};
use crate::prior_maps::{self, PriorMapError};
use crate::scene::Scene;

/// What to read and how to interpret it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BuildOptions {
    pub depth_dir: Option<PathBuf>,
    pub normal_dir: Option<PathBuf>,
    pub depth_kind: DepthKind,
    pub normal_frame: NormalFrame,
    pub normal_orientation: NormalOrientation,
    pub align: AlignParams,
    /// Only SfM points with a mean reprojection error below this (pixels)
    /// are used; `0` uses all.
    pub max_reprojection_error: f64,
    /// Views whose scale is outside `[lo, hi] ×` the median are dropped.
    pub scale_ratio: [f64; 2],
}

impl From<PriorMapError> for PriorsError {
    fn from(e: PriorMapError) -> PriorsError {
        PriorsError::Invalid {
            path: e.path,
            msg: e.msg,
        }
    }
}

fn aspect(path: &Path, e: AspectMismatch) -> PriorsError {
    PriorsError::Invalid {
        path: path.to_owned(),
        msg: e.to_string(),
    }
}

/// Result of the first pass for one view.
struct FirstPass {
    depth_file: Option<PathBuf>,
    fit: Result<ViewFit, DropReason>,
    samples: Samples,
    non_finite: usize,
}

fn first_pass(scene: &Scene, v: usize, opts: &BuildOptions) -> Result<FirstPass, PriorsError> {
    let view = &scene.views()[v];
    let none = |fit| FirstPass {
        depth_file: None,
        fit,
        samples: Samples::default(),
        non_finite: 0,
    };
    let Some(dir) = &opts.depth_dir else {
        return Ok(none(Err(DropReason::NoPrior)));
    };
    let Some(file) = prior_maps::find(dir, view.stem())? else {
        return Ok(none(Err(DropReason::NoPrior)));
    };
    let map = prior_maps::read_depth(&file)?;
    let cam = &view.camera;
    let (ids, xy) = scene.obs.of_view(v);
    let mut kps = Vec::with_capacity(ids.len());
    let mut zs = Vec::with_capacity(ids.len());
    for (&p, &uv) in ids.iter().zip(xy) {
        let p = p as usize;
        let err = scene.points.error[p] as f64;
        if opts.max_reprojection_error > 0.0
            && err.is_finite()
            && err >= opts.max_reprojection_error
        {
            continue;
        }
        let q = scene.points.xyz[p];
        let pc = cam
            .pose
            .world_to_camera(glam::DVec3::new(q[0] as f64, q[1] as f64, q[2] as f64));
        kps.push(uv);
        zs.push(pc.z);
    }
    let (w, h) = (
        cam.intrinsics.width as usize,
        cam.intrinsics.height as usize,
    );
    let samples = sample_correspondences(&map.image, opts.depth_kind, w, h, &kps, &zs)
        .map_err(|e| aspect(&file, e))?;
    let fit = fit_view(&samples.x, &samples.y, &opts.align);
    Ok(FirstPass {
        depth_file: Some(file),
        fit,
        samples,
        non_finite: map.non_finite,
    })
}

fn count_valid(data: &[f32], channels: usize) -> usize {
    data.chunks_exact(channels)
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .count()
}

/// Builds the artifact's files in `out` and returns the alignment report
/// (also written as `alignment.json`). `progress(done, total)` is called
/// as views finish the second pass.
pub fn build(
    scene: &Scene,
    opts: &BuildOptions,
    out: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Alignment, PriorsError> {
    let n = scene.views().len();
    let first: Vec<FirstPass> = (0..n)
        .into_par_iter()
        .map(|v| first_pass(scene, v, opts))
        .collect::<Result<_, _>>()?;
    let scales: Vec<Option<f64>> = first
        .iter()
        .map(|f| f.fit.as_ref().ok().map(|f| f.scale))
        .collect();
    let (median_scale, outliers) =
        scale_outliers(&scales, opts.scale_ratio[0], opts.scale_ratio[1]);

    let writer = PriorsWriter::new(out)?;
    let done = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<(Option<ViewRecord>, Option<DroppedView>, bool)> = first
        .into_par_iter()
        .zip(outliers)
        .enumerate()
        .map(|(v, (fp, outlier))| {
            let view = &scene.views()[v];
            let k = &view.camera.intrinsics;
            let (w, h) = (k.width as usize, k.height as usize);
            let fit = match (fp.fit, outlier) {
                (Ok(_), Some(reason)) | (Err(reason), _) => Err(reason),
                (Ok(f), None) => Ok(f),
            };
            let mut rec = ViewRecord {
                name: view.name.clone(),
                stem: view.stem().to_owned(),
                width: w,
                height: h,
                fit: None,
                has_depth: false,
                has_normal: false,
                valid_depth_pixels: 0,
                valid_normal_pixels: 0,
                non_finite_depth: fp.non_finite,
                non_finite_normal: 0,
                zero_normals: 0,
                normals_facing_away: None,
                sfm_median_rel_error: None,
            };
            if let (Ok(f), Some(file)) = (&fit, &fp.depth_file) {
                let map = prior_maps::read_depth(file)?;
                let d = aligned_depth(&map.image, opts.depth_kind, f, w, h)
                    .map_err(|e| aspect(file, e))?;
                writer.write_depth(&rec.stem, &d)?;
                rec.fit = Some(*f);
                rec.has_depth = true;
                rec.valid_depth_pixels = count_valid(&d.data, 1);
                rec.sfm_median_rel_error = median_relative_error(opts.depth_kind, f, &fp.samples);
            }
            let mut has_normal_file = false;
            if let Some(dir) = &opts.normal_dir
                && let Some(file) = prior_maps::find(dir, view.stem())?
            {
                has_normal_file = true;
                let map = prior_maps::read_normal(&file)?;
                let p = prepare_normals(&map.image, opts.normal_frame, opts.normal_orientation, k)
                    .map_err(|e| aspect(&file, e))?;
                writer.write_normal(&rec.stem, &p.normals)?;
                rec.has_normal = true;
                rec.non_finite_normal = map.non_finite;
                rec.zero_normals = p.zero;
                rec.valid_normal_pixels = count_valid(&p.normals.data, 3);
                rec.normals_facing_away = p.facing_away;
            }
            let dropped = fit.err().map(|reason| DroppedView {
                name: view.name.clone(),
                message: reason.to_string(),
                reason,
            });
            progress(
                done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1,
                n,
            );
            let any = rec.has_depth || rec.has_normal;
            Ok::<_, PriorsError>((any.then_some(rec), dropped, has_normal_file))
        })
        .collect::<Result<_, _>>()?;

    let mut a = Alignment {
        depth_kind: opts.depth_dir.as_ref().map(|_| opts.depth_kind),
        fit_space: opts.depth_dir.as_ref().map(|_| {
            if opts.depth_kind.fits_inverse_depth() {
                "inverse-depth".to_owned()
            } else {
                "depth".to_owned()
            }
        }),
        method: opts
            .depth_dir
            .as_ref()
            .map(|_| opts.align.method.to_string()),
        median_scale,
        views_total: n,
        views_with_depth: 0,
        views_with_normal: 0,
        missing_depth: Vec::new(),
        missing_normal: Vec::new(),
        views: Vec::new(),
        dropped: Vec::new(),
        absent: (opts.depth_dir.is_none() && opts.normal_dir.is_none()).then(|| {
            "no prior maps: the dataset has no priors/depth or priors/normal folder and none was given \
             (--depth-dir, --normal-dir); training runs the self-supervised geometry terms only"
                .to_owned()
        }),
    };
    for (v, (rec, dropped, has_normal_file)) in results.into_iter().enumerate() {
        let name = &scene.views()[v].name;
        if let Some(d) = &dropped
            && d.reason == DropReason::NoPrior
            && opts.depth_dir.is_some()
        {
            a.missing_depth.push(name.clone());
        }
        if opts.normal_dir.is_some() && !has_normal_file {
            a.missing_normal.push(name.clone());
        }
        if let Some(r) = rec {
            a.views_with_depth += r.has_depth as usize;
            a.views_with_normal += r.has_normal as usize;
            a.views.push(r);
        }
        if let Some(d) = dropped
            && opts.depth_dir.is_some()
        {
            a.dropped.push(d);
        }
    }
    writer.write_alignment(&a)?;
    Ok(a)
}
