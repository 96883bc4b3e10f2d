//! `urbangs-metrics`: scores a model on the scene's test views (PSNR, SSIM,
//! LPIPS(alex)) and, when the scene carries GT points and a mesh is wired
//! in, the mesh's precision / recall / F1 against them; plus the model's
//! size. The scoring is `urbangs_engine::metrics`; this binary finds the
//! files, renders, and writes the `metrics` artifact:
//!
//! ```text
//! OUT/metrics.json          means, per-view values, geometry, efficiency, notes
//! OUT/metrics.md            the same as markdown tables
//! OUT/renders/<stem>.png    render | ground truth, side by side
//! OUT/geometry_errors.png   from above: mesh samples missing the GT (red),
//!                           GT points the mesh misses (blue)
//! ```
//!
//! With a partition plan wired into `plan`, the same renders also give the
//! seamlessness check (`urbangs_engine::partition::seams`, on the `reference`
//! model too when one is wired in), in `metrics.json` under `seams`. It lives
//! here rather than in the merge stage because this stage already renders
//! every test view against its reference, and the report reads its output.
//!
//! Beside the mesh's scores, the oracle row: the mesh's recorded extraction
//! rerun on the scene's GT depth maps of the same views, scored the same
//! way (`urbangs_stages::geometry`).
//!
//! Anything that cannot be measured (no LPIPS weights, no GT geometry, no
//! mesh, no GT depth for the oracle) is `null` with the reason in `notes`,
//! never a made-up 0.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, anyhow, bail};
use serde::{Deserialize, Serialize};
use urbangs_artifacts::lpips_weights::{WEIGHTS_ENV, alex_lpips};
use urbangs_artifacts::metrics::{self, Metrics, Seams, ViewMetrics};
use urbangs_artifacts::model::{load_renderable, model_bytes, read_model};
use urbangs_artifacts::partition_plan::Plan;
use urbangs_artifacts::scene::Scene;
use urbangs_engine::image::side_by_side;
use urbangs_engine::metrics::geometry::CropVolume;
use urbangs_engine::metrics::image::render_and_score;
use urbangs_engine::metrics::lpips::AlexLpips;
use urbangs_engine::partition::seams::SeamCheck;
use urbangs_engine::raster::RenderOptions;
use urbangs_stages::geometry::{GeometrySettings, score_geometry};
use urbangs_stages::images::save_png;
use urbangs_stages::{InputDecl, Stage, StageContext, stage_main};

const RENDERS_DIR: &str = "renders";

#[derive(clap::Args, Serialize, Deserialize, Clone, Debug)]
struct MetricsParams {
    /// Score LPIPS(alex) v0.1 on the test views
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    lpips: bool,
    /// Other LPIPS(alex) v0.1 weights as safetensors (default: $URBANGS_LPIPS_WEIGHTS, else the built-in weights)
    // The environment variable is the param's default, so the runner's
    // resolved params, and with them the cache key, carry it: setting or
    // changing it reruns the metrics.
    #[arg(long, env = WEIGHTS_ENV)]
    lpips_weights: Option<PathBuf>,
    /// Geometry threshold dTau in scene units (default: 1.5 × mean NN spacing of the cropped GT)
    #[arg(long)]
    dtau: Option<f64>,
    /// Crop box for the geometry scores in the scene (COLMAP) frame: --crop=minx,miny,minz,maxx,maxy,maxz (default: the scene's evaluation crop, if it has one)
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    crop: Option<Vec<f64>>,
    /// Without --crop, score inside the evaluation crop the scene's GT defines (the synthetic city: the GT's extent)
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    scene_crop: bool,
    /// Refine the mesh's registration to the GT with point-to-point ICP (with scale) before scoring
    #[arg(long, default_value_t = false, action = clap::ArgAction::Set)]
    icp: bool,
    /// ICP pairs farther apart than this many dTau are ignored
    #[arg(long, default_value_t = 10.0)]
    icp_max_correspondence: f64,
    /// Background colour the model is rendered over, r,g,b in [0, 1] (as in training)
    #[arg(long, value_parser = urbangs_engine::config::parse_rgb, default_value = "0,0,0")]
    #[serde(with = "urbangs_engine::config::rgb_string")]
    background: [f32; 3],
    /// Write renders/<stem>.png (render | ground truth) for every test view
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    save_renders: bool,
    /// Seamlessness band half-width as a fraction of the image width (with a plan input)
    #[arg(long, default_value_t = 0.03)]
    seam_band: f64,
}

struct MetricsStage;

impl Stage for MetricsStage {
    const NAME: &'static str = "metrics";
    const ABOUT: &'static str = "Score a model on the test views (PSNR, SSIM, LPIPS) and its mesh against the GT points (precision, recall, F1, beside the oracle F1 of GT depth)";
    const INPUTS: &'static [InputDecl] = &[
        InputDecl {
            name: "model",
            help: "Model artifact to evaluate (the merged model)",
            required: true,
        },
        InputDecl {
            name: "scene",
            help: "Scene artifact (test views, GT geometry)",
            required: true,
        },
        InputDecl {
            name: "mesh",
            help: "Mesh artifact (mesh.ply) for the geometry scores",
            required: false,
        },
        InputDecl {
            name: "plan",
            help: "Partition artifact: adds the seamlessness check (PSNR along block boundaries vs away)",
            required: false,
        },
        InputDecl {
            name: "reference",
            help: "A model that was never partitioned (the pruned coarse model), scored on the same seam pixels (with plan)",
            required: false,
        },
    ];
    const OUTPUT_KIND: &'static str = metrics::KIND;
    const OUTPUT_SCHEMA: u32 = metrics::SCHEMA_VERSION;
    const OUTPUTS: &'static [&'static str] = &[metrics::JSON_FILE, metrics::TABLE_FILE];
    type Params = MetricsParams;

    fn run(ctx: &mut StageContext, p: &MetricsParams) -> anyhow::Result<()> {
        let background = p.background;
        let crop = p
            .crop
            .as_deref()
            .map(CropVolume::aabb_from_bounds)
            .transpose()
            .map_err(|e| anyhow!("crop: {e}"))?;
        let model_dir = ctx.input("model")?.to_path_buf();
        let scene = Scene::read(ctx.input("scene")?)?;
        let gaussians = load_renderable(&model_dir)
            .with_context(|| format!("reading the model {}", model_dir.display()))?;
        let mut notes = Vec::new();
        let lpips = lpips_network(ctx, p, &mut notes)?;
        let opts = RenderOptions {
            background,
            ..Default::default()
        };
        let seam_check = seam_check(ctx, p, &opts)?;
        let test = scene.test_indices()?;
        let out = ctx.out_dir().to_path_buf();
        if p.save_renders {
            std::fs::create_dir_all(out.join(RENDERS_DIR))?;
        }
        let pool = ctx.thread_pool()?;
        let net = lpips.as_ref();
        let mut seams = seam_check.as_ref().map(|_| Seams::new(p.seam_band));
        let mut views = Vec::with_capacity(test.len());
        for (done, &v) in test.iter().enumerate() {
            let view = &scene.views()[v];
            let reference = scene.load_image(v)?;
            let (outputs, scores) = pool
                .install(|| render_and_score(&gaussians, &view.camera, &opts, &reference, net))
                .map_err(anyhow::Error::msg)
                .with_context(|| format!("scoring test view '{}'", view.name))?;
            if let (Some(check), Some(seams)) = (&seam_check, &mut seams) {
                let gt_depth = scene
                    .load_gt_depth(v, outputs.depth.width, outputs.depth.height)
                    .with_context(|| format!("reading the GT depth of view '{}'", view.name))?;
                let (outcome, source) = pool
                    .install(|| check.score_view(&view.camera, &outputs, &reference, gt_depth))
                    .map_err(anyhow::Error::msg)
                    .with_context(|| format!("seam check of test view '{}'", view.name))?;
                seams.add(&view.name, outcome, source);
            }
            if p.save_renders {
                let path = out.join(RENDERS_DIR).join(format!("{}.png", view.stem()));
                save_png(&side_by_side(&outputs.rgb, &reference), &path)?;
            }
            let (done, total) = (done as u64 + 1, test.len() as u64);
            ctx.events
                .progress(done, total, &view.name, &scores.finite());
            views.push(ViewMetrics::new(&view.name, &scores));
        }

        let mut m = Metrics::from_views(views);
        m.notes.append(&mut notes);
        m.num_gaussians = Some(gaussians.len() as u64);
        m.model_bytes = Some(model_bytes(&model_dir).context("measuring the model")?);
        let settings = GeometrySettings {
            dtau: p.dtau,
            crop,
            scene_crop: p.scene_crop,
            icp: p.icp,
            icp_max_correspondence: p.icp_max_correspondence,
        };
        score_geometry(ctx, &scene, &settings, &mut m)?;
        if let Some(s) = seams {
            let s = s.summarise();
            ctx.events.info(s.summary_line(test.len()));
            m.add_seams(s);
        }
        ctx.events.info(m.summary_line());
        let label = scene
            .dir
            .file_name()
            .map_or_else(|| "scene".into(), |n| n.to_string_lossy().into_owned());
        m.write(&out, &label)
            .with_context(|| format!("writing the metrics into {}", out.display()))?;
        Ok(())
    }
}

/// The seamlessness check, when a plan is wired in: its layout and the
/// never-partitioned reference model, rendered like the model.
fn seam_check(
    ctx: &StageContext,
    p: &MetricsParams,
    render: &RenderOptions,
) -> anyhow::Result<Option<SeamCheck>> {
    if !ctx.has_input("plan") {
        if ctx.has_input("reference") {
            ctx.events
                .warn("a reference model without a plan has nothing to be compared on; ignored");
        }
        return Ok(None);
    }
    if p.seam_band.is_nan() || p.seam_band <= 0.0 || p.seam_band >= 0.5 {
        bail!(
            "seam_band {} must be a fraction of the image width in (0, 0.5)",
            p.seam_band
        );
    }
    let layout = Plan::read(ctx.input("plan")?)?.layout;
    let reference = if ctx.has_input("reference") {
        let dir = ctx.input("reference")?;
        let (g, _) = read_model(dir)
            .with_context(|| format!("reading the reference model {}", dir.display()))?;
        Some(g)
    } else {
        None
    };
    Ok(Some(SeamCheck {
        layout,
        band_fraction: p.seam_band,
        reference,
        render: render.clone(),
    }))
}

/// The LPIPS network from `lpips_weights` (which defaults to
/// `$URBANGS_LPIPS_WEIGHTS`), else from the built-in weights; none when
/// `lpips` is off. Weights that are given but unreadable are an error
/// (naming the file): the user asked for those.
fn lpips_network(
    ctx: &StageContext,
    p: &MetricsParams,
    notes: &mut Vec<String>,
) -> anyhow::Result<Option<AlexLpips>> {
    if !p.lpips {
        notes.push("lpips: absent, turned off (lpips=false)".into());
        return Ok(None);
    }
    let weights = p
        .lpips_weights
        .as_deref()
        .filter(|w| !w.as_os_str().is_empty());
    let (source, net) = alex_lpips(weights)?;
    ctx.events.info(format!("LPIPS(alex): {source}"));
    Ok(Some(net))
}

fn main() -> ExitCode {
    stage_main::<MetricsStage>()
}
