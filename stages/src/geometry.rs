//! The metrics stage's geometry scores (`urbangs-metrics`): the mesh
//! against the scene's GT points, and beside them the oracle row — the
//! mesh's recorded extraction (`mesh.json`'s `fusion`) rerun on the scene's
//! GT depth maps of the same views, scored with the same options. This
//! module finds and reads the files and fills [`Metrics`]; the scoring is
//! `urbangs_engine::metrics::{geometry, oracle}`.
//!
//! Crop: `--crop` when given, else the evaluation crop the scene's GT
//! defines (the synthetic city's GT extent) unless `scene_crop` is off.
//! What cannot be scored is `null` with the reason in the notes.

use std::path::Path;

use anyhow::Context;
use glam::DVec3;
use urbangs_artifacts::mesh::{read_fusion_record, read_mesh};
use urbangs_artifacts::metrics::Metrics;
use urbangs_artifacts::scene::Scene;
use urbangs_engine::metrics::error_map::top_down;
use urbangs_engine::metrics::geometry::{CropVolume, GeometryEvalOptions, evaluate_mesh_clouds};
use urbangs_engine::metrics::oracle::{Oracle, OracleFusion};

use crate::StageContext;
use crate::images::save_png;

/// The picture of where the geometry scores are lost, in the metrics
/// artifact (`urbangs_engine::metrics::error_map::top_down`).
pub const ERROR_MAP_FILE: &str = "geometry_errors.png";

/// Width in pixels of each of the error map's two panels.
const ERROR_MAP_WIDTH: usize = 640;

/// The metrics stage's geometry parameters.
#[derive(Clone, Debug)]
pub struct GeometrySettings {
    /// The threshold; `None` = the engine's default of the cropped GT.
    pub dtau: Option<f64>,
    /// An explicit crop, which wins over the scene's.
    pub crop: Option<CropVolume>,
    /// Without `crop`, use the scene's evaluation crop if it has one.
    pub scene_crop: bool,
    pub icp: bool,
    /// ICP pairs farther apart than this many dTau are ignored.
    pub icp_max_correspondence: f64,
}

/// Precision / recall / F1 of the mesh against the scene's GT points, or
/// notes saying why they are absent.
pub fn score_geometry(
    ctx: &StageContext,
    scene: &Scene,
    p: &GeometrySettings,
    m: &mut Metrics,
) -> anyhow::Result<()> {
    let has_gt = scene.info.gt.as_ref().is_some_and(|g| g.points.is_some());
    if !(has_gt && ctx.has_input("mesh")) {
        let why = match (has_gt, ctx.has_input("mesh")) {
            (false, false) => "the scene has no GT points and no mesh was given",
            (false, true) => "the scene has no GT points",
            _ => "no mesh was given (wire the mesh stage into the 'mesh' input)",
        };
        m.notes.push(format!(
            "precision/recall/f1 and the oracle row: absent, {why}"
        ));
        return Ok(());
    }
    let gt = scene
        .load_gt_points()
        .context("reading the GT points")?
        .expect("checked above");
    let scene_crop = scene.info.gt.as_ref().and_then(|g| g.crop.clone());
    let crop = match (p.crop.clone(), p.scene_crop, scene_crop) {
        (Some(c), _, _) => Some(c),
        (None, true, Some(c)) => {
            m.notes.push(format!(
                "geometry: scored inside the scene's evaluation crop {}",
                serde_json::to_string(&c).expect("crop volumes serialise")
            ));
            Some(c)
        }
        _ => None,
    };
    let mesh_dir = ctx.input("mesh")?;
    let mesh = read_mesh(mesh_dir).context("reading the mesh")?;
    let mut opts = GeometryEvalOptions {
        dtau: p.dtau,
        crop,
        ..Default::default()
    };
    if p.icp {
        opts = opts
            .with_icp_within(&gt.points, p.icp_max_correspondence)
            .context("the GT points (for dTau)")?;
    }
    ctx.events.info(format!(
        "geometry: {} mesh vertices / {} triangles against {} GT points ({})",
        mesh.positions.len(),
        mesh.triangles.len(),
        gt.points.len(),
        gt.source
    ));
    let pool = ctx.thread_pool()?;
    let (r, clouds) = pool
        .install(|| evaluate_mesh_clouds(&mesh, &gt.points, &opts))
        .with_context(|| format!("scoring the mesh against {}", gt.path.display()))?;
    m.set_geometry(&r);
    let b = &r.precision_misses;
    ctx.events.info(format!(
        "precision misses by distance to the GT: {:.1} % at 1-2 dTau, {:.1} % at 2-4, {:.1} % at 4-10, {:.1} % beyond 10 (of all mesh samples)",
        100.0 * b.within_2,
        100.0 * b.within_4,
        100.0 * b.within_10,
        100.0 * b.beyond_10
    ));
    let up = DVec3::from_array(scene.info.up);
    if let Some(img) = top_down(&clouds, up, ERROR_MAP_WIDTH) {
        save_png(&img, &ctx.out_dir().join(ERROR_MAP_FILE))?;
    }
    // The oracle is scored with the dTau the mesh was (the same GT, crop and ICP otherwise).
    opts.dtau = Some(r.dtau);
    match pool.install(|| oracle(scene, mesh_dir, &gt.points, &opts))? {
        Ok(o) => {
            ctx.events.info(format!(
                "oracle: {} GT depth maps fused with the mesh's extraction, {} triangles: P {:.4} R {:.4} F1 {:.4}",
                o.views,
                o.mesh.mesh.triangles.len(),
                o.report.precision,
                o.report.recall,
                o.report.f1
            ));
            m.set_oracle(&o.report);
        }
        Err(why) => m.notes.push(format!("f1_oracle: absent, {why}")),
    }
    Ok(())
}

/// The oracle row: the mesh's recorded extraction run on the GT depth maps
/// of the views it fused, scored against `gt` with `opts`; `Ok(Err(reason))`
/// when the scene or the mesh lacks what that needs.
fn oracle(
    scene: &Scene,
    mesh_dir: &Path,
    gt: &[[f64; 3]],
    opts: &GeometryEvalOptions,
) -> anyhow::Result<Result<Oracle, String>> {
    let Some(record) = read_fusion_record(mesh_dir).map_err(anyhow::Error::msg)? else {
        return Ok(Err(
            "the mesh artifact does not record its fusion (mesh.json 'fusion'); rerun the mesh stage"
                .into(),
        ));
    };
    let mut fusion = OracleFusion::new(record.extraction).context("the mesh's extraction")?;
    for name in &record.views {
        let Some(v) = scene.views().iter().position(|x| &x.name == name) else {
            return Ok(Err(format!(
                "the mesh fused view '{name}', which the scene does not have"
            )));
        };
        let view = &scene.views()[v];
        let k = view.camera.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        if view.gt_depth.is_none() {
            return Ok(Err(format!(
                "the scene has no GT depth maps (view '{name}' has none)"
            )));
        }
        let Some(depth) = scene
            .load_gt_depth(v, w, h)
            .with_context(|| format!("reading the GT depth of view '{name}'"))?
        else {
            return Ok(Err(format!(
                "the GT depth of view '{name}' is not at the stored image size {w}x{h}"
            )));
        };
        fusion
            .add(&view.camera, &depth.data)
            .with_context(|| format!("fusing the GT depth of view '{name}'"))?;
    }
    let o = fusion
        .score(gt, opts)
        .context("scoring the oracle mesh (GT depth, the mesh's extraction)")?;
    Ok(Ok(o))
}
