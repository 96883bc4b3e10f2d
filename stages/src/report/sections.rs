//! What the report shows, gathered from the run's artifacts (every input
//! but `metrics` optional) and its run record: the stage table, Gaussian
//! counts, per-view pictures rendered from the scored model, training
//! curves, SAGP, the partition, the mesh and the splat viewer. Every score
//! is read from `metrics.json`, never recomputed; a render whose PSNR
//! disagrees with it is flagged in the notes.

use std::path::{Path, PathBuf};

use anyhow::{Context, anyhow};
use glam::DVec3;
use serde::{Deserialize, Serialize};
use urbangs_artifacts::manifest::Manifest;
use urbangs_artifacts::metrics::Metrics;
use urbangs_artifacts::model::{read_model, read_model_info};
use urbangs_artifacts::partition_plan::{PICTURE_FILE, Plan};
use urbangs_artifacts::ply_mesh::read_ply_mesh;
use urbangs_artifacts::run_record::{JobState, RunRecord};
use urbangs_artifacts::scene::Scene;
use urbangs_artifacts::sfm::summary::SfmSummary;
use urbangs_engine::image::ImageF32;
use urbangs_engine::loss::dnormal::depth_to_normals;
use urbangs_engine::mesh::preview::{orbit_cameras, render_mesh, simplify};
use urbangs_engine::metrics::psnr::psnr;
use urbangs_engine::raster::{CpuRasterizer, Rasterizer, RenderOptions};
use urbangs_engine::train::trainer::CurvePoint;
use urbangs_engine::viz::{depth_preview, error_heat_map, normal_preview};

use super::html::{
    ASSETS_DIR, BlockRow, JobRow, MeshSection, PartitionSection, Picture, Report, RunSection,
    SagpSection, ViewPanel, add_asset, mesh_viewer_data,
};
use super::plot::{Series, line_plot};
use crate::StageContext;
use crate::geometry::ERROR_MAP_FILE;
use crate::images::{save_png, select_views};
use crate::view::{self, ViewerOptions};

/// Files of the sagp artifact the report shows.
const SAGP_REPORT: &str = "sagp_report.json";
const SAGP_HISTOGRAM: &str = "sagp_histogram.svg";
const TRAIN_STATS: &str = "train_stats.json";
const VIEWER_DATA: &str = "viewer-data.js";
/// Accumulated opacity below which the rendered depth is not trusted for
/// the D-Normal (as the mesh stage's `alpha_min`).
const DNORMAL_MIN_ALPHA: f32 = 0.5;

#[derive(clap::Args, Serialize, Deserialize, Clone, Debug)]
pub struct ReportParams {
    /// Page title
    #[arg(long, default_value = "UrbanGS run")]
    pub title: String,
    /// Views shown with pictures: test:N (N evenly spaced test views), test, all, or comma-separated names/stems
    #[arg(long, default_value = "test:4")]
    pub views: String,
    /// Mean absolute RGB error at which the error heat map saturates
    #[arg(long, default_value_t = 0.25)]
    pub error_scale: f32,
    /// Orbit previews of the mesh
    #[arg(long, default_value_t = 3)]
    pub mesh_previews: usize,
    /// Size of the mesh previews, WIDTHxHEIGHT
    #[arg(long, default_value = "480x360")]
    pub mesh_preview_size: String,
    /// Triangles of the simplified mesh in the page's interactive viewer (0: no viewer)
    #[arg(long, default_value_t = 20000)]
    pub viewer_triangles: usize,
    /// Size limit of the splat viewer's model data in MB; above it the viewer gets the most opaque Gaussians (0: no splat viewer)
    #[arg(long, default_value_t = view::DEFAULT_MAX_MB)]
    pub splat_viewer_mb: f64,
    /// Highest SH degree the splat viewer gets (lower: a smaller page)
    #[arg(long, default_value_t = view::DEFAULT_SH_DEGREE)]
    pub splat_viewer_sh_degree: u32,
    /// Run record to summarise when run by hand (the runner passes its own)
    #[arg(long)]
    pub run_record: Option<PathBuf>,
}

/// Everything the page shows, gathered from the stage's inputs; pictures
/// and assets are written into the output folder on the way.
pub fn gather(ctx: &mut StageContext, p: &ReportParams) -> anyhow::Result<Report> {
    let metrics_dir = ctx.input("metrics")?.to_owned();
    let metrics = Metrics::read(&metrics_dir).map_err(anyhow::Error::msg)?;
    let out = ctx.out_dir().to_owned();
    let mut r = Report {
        title: p.title.clone(),
        metrics,
        ..Default::default()
    };
    let scene = match opt_input(ctx, "scene") {
        Some(d) => {
            Some(Scene::read(&d).with_context(|| format!("reading the scene {}", d.display()))?)
        }
        None => None,
    };
    if let Some(s) = &scene {
        r.dataset = Some(format!(
            "{} ({}, {} views)",
            s.info.dataset.label,
            s.info.dataset.kind,
            s.views().len()
        ));
    }
    run_section(ctx, p, &mut r);
    r.geometry_supervision = geometry_supervision(ctx)?;
    gaussian_counts(ctx, &mut r)?;
    match (&scene, opt_input(ctx, "model")) {
        (Some(scene), Some(model)) => {
            view_panels(ctx, p, scene, &model, &metrics_dir, &out, &mut r)?
        }
        _ => r.notes.push(
            "per-view pictures: absent, the report needs the scene and model inputs to render them"
                .into(),
        ),
    }
    curves(ctx, &mut r)?;
    sagp_section(ctx, &out, &mut r)?;
    partition_section(ctx, &out, &mut r)?;
    mesh_section(ctx, p, scene.as_ref(), &metrics_dir, &out, &mut r)?;
    if let Some(d) = opt_input(ctx, "sfm") {
        r.sfm = Some(SfmSummary::read(&d)?);
    }
    splat_viewer_section(ctx, p, scene.as_ref(), &metrics_dir, &out, &mut r)?;
    Ok(r)
}

/// How the coarse stage supervised its geometry terms, from its
/// `train_stats.json` (training views with monocular priors).
fn geometry_supervision(ctx: &StageContext) -> anyhow::Result<Option<String>> {
    let Some(dir) = opt_input(ctx, "coarse") else {
        return Ok(None);
    };
    let path = dir.join(TRAIN_STATS);
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Ok(None);
    };
    let stats: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("reading {}", path.display()))?;
    let count = |k: &str| stats.get(k).and_then(serde_json::Value::as_u64);
    Ok(match (count("views_with_priors"), count("train_views")) {
        (Some(0), Some(_)) => Some(
            "self-supervised: the dataset has no monocular priors, so the normal and inverse-depth \
             priors were off and D-Normal was compared with the rendered normals"
                .into(),
        ),
        (Some(with), Some(all)) => Some(format!(
            "monocular depth/normal priors on {with} of {all} training views"
        )),
        _ => None,
    })
}

fn opt_input(ctx: &StageContext, name: &str) -> Option<PathBuf> {
    ctx.has_input(name)
        .then(|| ctx.input(name).ok().map(Path::to_path_buf))
        .flatten()
}

fn job_label(stage: &str, item: Option<usize>) -> String {
    match item {
        Some(i) => format!("{stage}[{i}]"),
        None => stage.to_owned(),
    }
}

/// The stage table from the run record; a missing record is a note, not
/// a failure (a stage run by hand has none).
fn run_section(ctx: &StageContext, p: &ReportParams, r: &mut Report) {
    let Some(path) = p.run_record.clone().or_else(|| ctx.spec.run_record.clone()) else {
        r.notes.push(
            "stages: absent, no run record (the runner passes one; by hand use --run-record)"
                .into(),
        );
        return;
    };
    let record: RunRecord = match std::fs::read_to_string(&path)
        .map_err(|e| e.to_string())
        .and_then(|t| serde_json::from_str(&t).map_err(|e| e.to_string()))
    {
        Ok(rec) => rec,
        Err(e) => {
            r.notes.push(format!(
                "stages: absent, cannot read the run record {}: {e}",
                path.display()
            ));
            return;
        }
    };
    let history = path.parent().map(RunRecord::load_all).unwrap_or_default();
    let own_key = ctx.spec.cache_key.as_deref();
    let jobs = record
        .jobs
        .iter()
        .map(|j| {
            let mut row = JobRow {
                label: job_label(&j.stage, j.item),
                state: serde_json::to_value(j.state)
                    .ok()
                    .and_then(|v| v.as_str().map(str::to_owned))
                    .unwrap_or_default(),
                wall_s: j.wall_s,
                peak_rss_kib: j.peak_rss_kib,
                measured_in: None,
            };
            if j.stage == ctx.spec.stage && j.key.as_deref() == own_key && own_key.is_some() {
                row.state = "running".into();
                row.measured_in = Some("(this report)".into());
            } else if j.state == JobState::Cached
                && let Some(key) = &j.key
            {
                match RunRecord::executed_in(&history, &j.stage, j.item, key) {
                    Some((run, e)) => {
                        row.wall_s = e.wall_s;
                        row.peak_rss_kib = e.peak_rss_kib;
                        row.measured_in = Some(run.run_id.clone());
                    }
                    None => row.measured_in = Some("(no record left)".into()),
                }
            }
            row
        })
        .collect();
    r.run = Some(RunSection {
        run_id: record.run_id.clone(),
        status: serde_json::to_value(record.status)
            .ok()
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_default(),
        command: record.args.join(" "),
        jobs,
    });
}

/// Refined block models in input order with their block index.
fn blocks(ctx: &StageContext) -> anyhow::Result<Vec<(usize, PathBuf, u64)>> {
    if !ctx.has_input("blocks") {
        return Ok(Vec::new());
    }
    ctx.input_list("blocks")?
        .into_iter()
        .enumerate()
        .map(|(i, d)| {
            let info = read_model_info(&d)
                .with_context(|| format!("reading block model {}", d.display()))?;
            let block = info.info["block"].as_u64().map_or(i, |b| b as usize);
            Ok((block, d, info.gaussians as u64))
        })
        .collect()
}

fn gaussian_counts(ctx: &StageContext, r: &mut Report) -> anyhow::Result<()> {
    for (name, label) in [("coarse", "coarse training"), ("sagp", "SAGP pruning")] {
        if let Some(d) = opt_input(ctx, name) {
            let info = read_model_info(&d)
                .with_context(|| format!("reading the {name} model {}", d.display()))?;
            r.gaussians.push((label.into(), info.gaussians as u64));
        }
    }
    for (b, _, n) in blocks(ctx)? {
        r.gaussians.push((format!("refining block {b} (owned)"), n));
    }
    if let Some(d) = opt_input(ctx, "model") {
        let info =
            read_model_info(&d).with_context(|| format!("reading the model {}", d.display()))?;
        r.gaussians
            .push(("merge (final model)".into(), info.gaussians as u64));
    }
    Ok(())
}

/// Ground truth, render, error, depth, normals and D-Normal of the chosen
/// views, rendered from the model exactly as the metrics stage did.
fn view_panels(
    ctx: &StageContext,
    p: &ReportParams,
    scene: &Scene,
    model_dir: &Path,
    metrics_dir: &Path,
    out: &Path,
    r: &mut Report,
) -> anyhow::Result<()> {
    let picked = select_views(scene, &p.views).context("param views")?;
    let (gaussians, _) = read_model(model_dir)
        .with_context(|| format!("reading the model {}", model_dir.display()))?;
    let opts = RenderOptions {
        background: metrics_background(metrics_dir)?,
        ..Default::default()
    };
    let dir = out.join(ASSETS_DIR).join("views");
    std::fs::create_dir_all(&dir)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(ctx.threads())
        .build()?;
    for (done, &v) in picked.iter().enumerate() {
        let view = &scene.views()[v];
        let gt = scene.load_image(v)?;
        let (o, _) = pool
            .install(|| CpuRasterizer.forward(&gaussians, &view.camera, &opts))
            .map_err(|e| anyhow!("{e}"))
            .with_context(|| format!("rendering view '{}'", view.name))?;
        let scored = r.metrics.views.iter().find(|m| m.name == view.name);
        if let Some(expected) = scored.and_then(|m| m.psnr) {
            let got = psnr(&o.rgb, &gt).map_err(|e| anyhow!("{e}"))?;
            if (got - expected).abs() > 1e-6 * expected.abs().max(1.0) {
                r.notes.push(format!(
                    "view {}: the render here scores PSNR {got:.4} but metrics.json says {expected:.4}; \
                     the model input is not the model the metrics scored",
                    view.name
                ));
            }
        }
        let mut clamped = o.rgb.clone();
        clamped.data.iter_mut().for_each(|x| *x = x.clamp(0.0, 1.0));
        let valid: Vec<bool> = o
            .alpha
            .data
            .iter()
            .zip(&o.depth.data)
            .map(|(&a, &d)| a >= DNORMAL_MIN_ALPHA && d > 0.0)
            .collect();
        let dn = depth_to_normals(&o.depth.data, &view.camera.intrinsics, &valid);
        let dn = ImageF32::from_vec(o.depth.width, o.depth.height, 3, dn);
        let stem = view.stem();
        let pictures: [(&str, ImageF32, String); 6] = [
            ("gt", gt.clone(), "ground truth".into()),
            ("render", clamped.clone(), "render".into()),
            (
                "error",
                error_heat_map(&clamped, &gt, p.error_scale),
                format!("|render − GT|, turbo 0 → {}", p.error_scale),
            ),
            (
                "depth",
                depth_preview(&o.depth),
                "rendered depth D̂ (near = red)".into(),
            ),
            (
                "normal",
                normal_preview(&o.normal),
                "rendered normals N̂ (camera frame)".into(),
            ),
            (
                "dnormal",
                normal_preview(&dn),
                format!("D-Normal from D̂ (α ≥ {DNORMAL_MIN_ALPHA})"),
            ),
        ];
        let mut panel = ViewPanel {
            name: view.name.clone(),
            pictures: Vec::new(),
        };
        for (kind, img, caption) in pictures {
            let name = format!("{stem}_{kind}.png");
            save_png(&img, &dir.join(&name))?;
            panel.pictures.push(Picture {
                path: format!("{}/views/{name}", ASSETS_DIR),
                caption,
            });
        }
        r.views.push(panel);
        ctx.events
            .progress(done as u64 + 1, picked.len() as u64, &view.name, &[]);
    }
    Ok(())
}

/// The background the metrics rendered with (the report's pictures and
/// viewer use it too).
fn metrics_background(metrics_dir: &Path) -> anyhow::Result<[f32; 3]> {
    let manifest = Manifest::read(metrics_dir)?;
    Ok(
        match manifest.params.get("background").and_then(|v| v.as_str()) {
            Some(s) => urbangs_engine::config::parse_rgb(s)
                .map_err(anyhow::Error::msg)
                .with_context(|| format!("the metrics' background in {}", metrics_dir.display()))?,
            None => [0.0; 3],
        },
    )
}

#[derive(Deserialize)]
struct TrainStats {
    loss_curves: Vec<CurvePoint>,
}

fn read_stats(dir: &Path) -> anyhow::Result<Option<Vec<CurvePoint>>> {
    let path = dir.join(TRAIN_STATS);
    if !path.is_file() {
        return Ok(None);
    }
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let s: TrainStats =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    Ok(Some(s.loss_curves))
}

/// Moving mean over `k` points: a single view's PSNR jumps with the view.
fn smooth(v: &[(f64, f64)], k: usize) -> Vec<(f64, f64)> {
    (0..v.len())
        .map(|i| {
            let lo = i.saturating_sub(k / 2);
            let hi = (i + k / 2 + 1).min(v.len());
            let m = v[lo..hi].iter().map(|p| p.1).sum::<f64>() / (hi - lo) as f64;
            (v[i].0, m)
        })
        .collect()
}

fn curves(ctx: &StageContext, r: &mut Report) -> anyhow::Result<()> {
    let mut runs: Vec<(String, Vec<CurvePoint>)> = Vec::new();
    if let Some(d) = opt_input(ctx, "coarse")
        && let Some(c) = read_stats(&d)?
    {
        runs.push(("coarse".into(), c));
    }
    for (b, d, _) in blocks(ctx)? {
        if let Some(c) = read_stats(&d)? {
            runs.push((format!("block {b}"), c));
        }
    }
    if runs.is_empty() {
        r.notes.push(
            "training curves: absent, no train_stats.json (wire the coarse and blocks inputs)"
                .into(),
        );
        return Ok(());
    }
    type Term = fn(&CurvePoint) -> f64;
    let terms: [(&str, Term); 7] = [
        ("total", |c| c.terms.total),
        ("L1", |c| c.terms.l1),
        ("1 − SSIM", |c| 1.0 - c.terms.ssim),
        ("normal", |c| c.terms.normal),
        ("D-Normal", |c| c.terms.dnormal),
        ("inverse depth", |c| c.terms.inv_depth),
        ("flatten", |c| c.terms.flatten),
    ];
    if let Some((name, c)) = runs.iter().find(|(n, _)| n == "coarse").or(runs.first()) {
        let series: Vec<Series> = terms
            .iter()
            .filter(|(_, f)| c.iter().any(|p| f(p) != 0.0))
            .map(|(label, f)| Series {
                name: (*label).into(),
                points: c.iter().map(|p| (p.iteration as f64, f(p))).collect(),
            })
            .collect();
        r.curves.push(line_plot(
            &format!("Loss terms ({name})"),
            "iteration",
            &series,
            true,
        ));
    }
    let per_run = |f: Term, k: usize| -> Vec<Series> {
        runs.iter()
            .map(|(n, c)| Series {
                name: n.clone(),
                points: smooth(
                    &c.iter()
                        .map(|p| (p.iteration as f64, f(p)))
                        .collect::<Vec<_>>(),
                    k,
                ),
            })
            .collect()
    };
    r.curves.push(line_plot(
        "PSNR of the training view (dB, moving mean of 9)",
        "iteration",
        &per_run(|c| c.psnr, 9),
        false,
    ));
    r.curves.push(line_plot(
        "#Gaussians",
        "iteration",
        &per_run(|c| c.gaussians as f64, 1),
        false,
    ));
    if runs.len() > 1 {
        r.curves.push(line_plot(
            "Total loss per run",
            "iteration",
            &per_run(|c| c.terms.total, 1),
            true,
        ));
    }
    Ok(())
}

fn sagp_section(ctx: &StageContext, out: &Path, r: &mut Report) -> anyhow::Result<()> {
    let Some(d) = opt_input(ctx, "sagp") else {
        return Ok(());
    };
    let path = d.join(SAGP_REPORT);
    let Ok(text) = std::fs::read_to_string(&path) else {
        r.notes
            .push(format!("SAGP: no {SAGP_REPORT} in {}", d.display()));
        return Ok(());
    };
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let count = |k: &str| {
        v[k].as_u64()
            .ok_or_else(|| anyhow!("{}: '{k}' is not a count", path.display()))
    };
    let histogram = if d.join(SAGP_HISTOGRAM).is_file() {
        Some(Picture {
            path: add_asset(out, &d.join(SAGP_HISTOGRAM), SAGP_HISTOGRAM)?,
            caption: "score histogram (bar height √count; red line: the pruning cut)".into(),
        })
    } else {
        None
    };
    r.sagp = Some(SagpSection {
        method: v["method"].as_str().unwrap_or("sagp").to_owned(),
        before: count("gaussians_before")?,
        after: count("gaussians_after")?,
        histogram,
    });
    Ok(())
}

fn partition_section(ctx: &StageContext, out: &Path, r: &mut Report) -> anyhow::Result<()> {
    let Some(d) = opt_input(ctx, "plan") else {
        return Ok(());
    };
    let plan = Plan::read(&d)?;
    let refined = blocks(ctx)?;
    let picture = if d.join(PICTURE_FILE).is_file() {
        Some(Picture {
            path: add_asset(out, &d.join(PICTURE_FILE), PICTURE_FILE)?,
            caption: "partition: blocks, Gaussians by owner, cameras (contracted space, top-down)"
                .into(),
        })
    } else {
        None
    };
    r.partition = Some(PartitionSection {
        picture,
        blocks: plan
            .blocks
            .iter()
            .map(|b| BlockRow {
                index: b.index,
                owned: b.num_owned,
                shared: b.num_shared,
                views: b.views.len(),
                refined: b.refine,
                gaussians_after: refined.iter().find(|x| x.0 == b.index).map(|x| x.2),
            })
            .collect(),
    });
    Ok(())
}

fn mesh_section(
    ctx: &StageContext,
    p: &ReportParams,
    scene: Option<&Scene>,
    metrics_dir: &Path,
    out: &Path,
    r: &mut Report,
) -> anyhow::Result<()> {
    let Some(d) = opt_input(ctx, "mesh") else {
        return Ok(());
    };
    let (w, h) = p
        .mesh_preview_size
        .split_once('x')
        .and_then(|(a, b)| Some((a.trim().parse::<u32>().ok()?, b.trim().parse::<u32>().ok()?)))
        .filter(|&(a, b)| a > 0 && b > 0)
        .ok_or_else(|| {
            anyhow!(
                "mesh_preview_size '{}' is not WIDTHxHEIGHT",
                p.mesh_preview_size
            )
        })?;
    let ply = d.join(urbangs_artifacts::mesh::PLY_FILE);
    let mesh =
        read_ply_mesh(&ply).with_context(|| format!("reading the mesh {}", ply.display()))?;
    let up = scene.map_or(DVec3::Z, |s| DVec3::from_array(s.info.up));
    let dir = out.join(ASSETS_DIR).join("mesh");
    std::fs::create_dir_all(&dir)?;
    let mut previews = Vec::new();
    for (i, cam) in orbit_cameras(&mesh, up, p.mesh_previews, 35.0, w, h)
        .iter()
        .enumerate()
    {
        let img = render_mesh(&mesh, cam, [1.0; 3]);
        let name = format!("preview_{i}.png");
        save_png(&img, &dir.join(&name))?;
        previews.push(Picture {
            path: format!("{}/mesh/{name}", ASSETS_DIR),
            caption: format!("orbit view {} of {}", i + 1, p.mesh_previews),
        });
    }
    // The mesh from the first pictured test view, next to its ground truth.
    if let (Some(scene), Some(panel)) = (scene, r.views.first())
        && let Some(view) = scene.views().iter().find(|v| v.name == panel.name)
    {
        let img = render_mesh(&mesh, &view.camera, [1.0; 3]);
        save_png(&img, &dir.join("from_view.png"))?;
        previews.push(Picture {
            path: format!("{}/mesh/from_view.png", ASSETS_DIR),
            caption: format!("from test view {}", view.name),
        });
    }
    // Where the geometry scores are lost, if the metrics scored the mesh.
    let errors = metrics_dir.join(ERROR_MAP_FILE);
    if errors.is_file() {
        previews.push(Picture {
            path: add_asset(out, &errors, &format!("mesh/{ERROR_MAP_FILE}"))?,
            caption: "from above, left: mesh samples, red where farther than dTau from the GT \
                      (precision misses); right: GT points, blue where farther than dTau from the \
                      mesh (recall misses); the colour is the share of a cell's points that miss"
                .into(),
        });
    }
    for name in [
        urbangs_artifacts::mesh::GLB_FILE,
        urbangs_artifacts::mesh::PLY_FILE,
    ] {
        let f = d.join(name);
        if f.is_file() {
            r.files.push((add_asset(out, &f, name)?, name.into()));
        }
    }
    let mut section = MeshSection {
        vertices: Some(mesh.positions.len() as u64),
        triangles: Some(mesh.triangles.len() as u64),
        previews,
        ..Default::default()
    };
    if p.viewer_triangles > 0 && !mesh.triangles.is_empty() {
        let small = simplify(&mesh, p.viewer_triangles);
        let path = dir.join(VIEWER_DATA);
        std::fs::write(&path, mesh_viewer_data(&small, up.to_array()))
            .with_context(|| format!("writing {}", path.display()))?;
        section.viewer_data = Some(format!("{}/mesh/{VIEWER_DATA}", ASSETS_DIR));
        section.viewer_triangles = Some(small.triangles.len() as u64);
    }
    r.mesh = Some(section);
    Ok(())
}

/// The splat viewer of the model the metrics scored, with the scene's
/// cameras, block colours from the plan and the mesh viewer's data.
fn splat_viewer_section(
    ctx: &StageContext,
    p: &ReportParams,
    scene: Option<&Scene>,
    metrics_dir: &Path,
    out: &Path,
    r: &mut Report,
) -> anyhow::Result<()> {
    let Some(model_dir) = opt_input(ctx, "model") else {
        return Ok(());
    };
    if p.splat_viewer_mb == 0.0 {
        return Ok(());
    }
    let (gaussians, _) = read_model(&model_dir)
        .with_context(|| format!("reading the model {}", model_dir.display()))?;
    let plan = opt_input(ctx, "plan").map(|d| Plan::read(&d)).transpose()?;
    let opts = ViewerOptions {
        max_mb: p.splat_viewer_mb,
        sh_degree: p.splat_viewer_sh_degree,
        background: metrics_background(metrics_dir)?,
    };
    let mesh_data = r.mesh.as_ref().and_then(|m| m.viewer_data.clone());
    let section = view::write_viewer(out, &gaussians, scene, plan.as_ref(), mesh_data, &opts)?;
    if let Some(note) = &section.limit_note {
        r.notes.push(format!("{note} (splat_viewer_mb)"));
    }
    r.splats = Some(section);
    Ok(())
}
