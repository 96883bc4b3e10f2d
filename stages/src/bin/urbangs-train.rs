//! `urbangs-train`: scene (+ priors) → a trained Gaussian model. Used twice
//! in the pipeline: `mode=coarse` (all training views, the global model) and
//! `mode=refine` (one partition block: its views, its Gaussians trained, the
//! rest frozen, only the owned ones written). The optimisation itself is
//! `urbangs_engine::train::trainer`; this binary loads inputs, maps params,
//! checkpoints into the work directory, reports progress and writes outputs.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use serde_json::json;
use urbangs_artifacts::model::{KIND, SCHEMA_VERSION, read_model, write_model};
use urbangs_artifacts::partition_plan::Plan;
use urbangs_artifacts::priors::Priors as PriorsArtifact;
use urbangs_artifacts::scene::{Scene, Split};
use urbangs_engine::densify::{PruneSchedule, PruneScorer};
use urbangs_engine::gaussians::Gaussians;
use urbangs_engine::image::ImageF32;
use urbangs_engine::loss::inverse_depth::Confidence;
use urbangs_engine::loss::ssim::{SsimConvention, ssim};
use urbangs_engine::raster::{Rasterizer, RenderOptions};
use urbangs_engine::sagp::hook::ScorePruner;
use urbangs_engine::sagp::{PruneMethod, PruneRule};
use urbangs_engine::train::engine::TrainState;
use urbangs_engine::train::init;
use urbangs_engine::train::sky::{self, SkyLayout, SkySphere};
use urbangs_engine::train::trainer::{TrainConfig, TrainView, Trainer};
use urbangs_stages::{InputDecl, Stage, StageContext, stage_main};
use urbangs_wgpu::{AnyRasterizer, Backend};

#[derive(clap::Args, Serialize, Deserialize, Clone, Debug)]
struct TrainParams {
    /// coarse (all training views, global model) or refine (one partition block)
    #[arg(long, default_value = "coarse")]
    mode: String,
    /// Total iterations
    #[arg(long, default_value_t = 30_000)]
    iterations: u64,
    /// When above 0, train this many iterations per training view instead of `iterations` (a refine block then gets iterations in proportion to its views, so every view is visited as often as in a one-block run)
    #[arg(long, default_value_t = 0.0)]
    iterations_per_view: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Highest SH degree of the model
    #[arg(long, default_value_t = 3)]
    sh_degree: u32,
    /// Active SH degree rises by one every this many iterations
    #[arg(long, default_value_t = 1000)]
    sh_degree_interval: u64,
    /// Random Gaussians when the scene has no sparse points
    #[arg(long, default_value_t = 100_000)]
    random_init: usize,
    #[arg(long, default_value_t = 1.6e-4)]
    position_lr_init: f64,
    #[arg(long, default_value_t = 1.6e-6)]
    position_lr_final: f64,
    #[arg(long, default_value_t = 2.5e-3)]
    sh_dc_lr: f64,
    /// SH rest rate = sh_dc_lr / this
    #[arg(long, default_value_t = 20.0)]
    sh_rest_divisor: f64,
    #[arg(long, default_value_t = 0.05)]
    opacity_lr: f64,
    #[arg(long, default_value_t = 5e-3)]
    scaling_lr: f64,
    #[arg(long, default_value_t = 1e-3)]
    rotation_lr: f64,
    /// Adaptive density control on/off
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    densify: bool,
    #[arg(long, default_value_t = 2e-4)]
    densify_grad_threshold: f32,
    #[arg(long, default_value_t = 0.01)]
    percent_dense: f32,
    #[arg(long, default_value_t = 0.005)]
    min_opacity: f32,
    /// Floor of the scaled densification interval (3DGS: 100 at 30k)
    #[arg(long, default_value_t = 100)]
    densify_min_interval: u64,
    /// Floor of the scaled opacity-reset interval (3DGS: 3000 at 30k)
    #[arg(long, default_value_t = 1000)]
    opacity_reset_min_interval: u64,
    /// Hard cap on the number of Gaussians (memory budget)
    #[arg(long, default_value_t = 5_000_000)]
    max_gaussians: usize,
    /// λ of (1−λ)·L1 + λ·(1−SSIM)
    #[arg(long, default_value_t = 0.2)]
    lambda_dssim: f32,
    /// λ1: normal prior loss L_n (0 disables)
    #[arg(long, default_value_t = 0.05)]
    w_normal: f32,
    /// λ2: D-Normal loss L_dn (0 disables)
    #[arg(long, default_value_t = 0.05)]
    w_dnormal: f32,
    /// λ3: confidence-weighted inverse-depth loss (0 disables)
    #[arg(long, default_value_t = 0.5)]
    w_inv_depth: f32,
    /// λs: flattening loss L_s (0 disables)
    #[arg(long, default_value_t = 1.0)]
    w_flatten: f32,
    /// Geometry-aware confidence w_d on/off (off: w_d = 1)
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    confidence: bool,
    /// γ_d of w_d's direction term (paper's equation: 0.01; its ablation table says 0.1)
    #[arg(long, default_value_t = 0.01)]
    confidence_gamma: f32,
    /// τ of w_d's magnitude term (paper's equation: 0.1; its ablation table says 0.01)
    #[arg(long, default_value_t = 0.1)]
    confidence_tau: f32,
    /// Geometry terms from this fraction of training on
    #[arg(long, default_value_t = 0.2)]
    geometry_from: f64,
    /// Geometry terms skip pixels with less accumulated opacity
    #[arg(long, default_value_t = 0.5)]
    geometry_min_alpha: f32,
    /// Pruning hooks at these fractions of training, comma separated (paper: 0.2333,0.5,0.8333)
    #[arg(long, default_value = "")]
    prune_at: String,
    /// Scorer of the pruning hook: sagp, lightgaussian, lwp or opacity
    #[arg(long, default_value = "opacity")]
    prune_method: String,
    /// Fraction of Gaussians each pruning hook removes
    #[arg(long, default_value_t = 0.1)]
    prune_fraction: f64,
    /// Background colour (r,g,b in [0,1])
    #[arg(long, default_value = "0,0,0")]
    background: String,
    /// Sky Gaussians on a sphere beyond the scene (coarse mode): auto (when the depth priors mark sky pixels), on or off
    #[arg(long, default_value = "auto")]
    sky: String,
    /// Sky sphere radius as a multiple of the farthest camera / 95th-percentile sparse point from the mean camera centre
    #[arg(long, default_value_t = 10.0)]
    sky_radius_factor: f64,
    /// Spacing of the sky Gaussians, in pixels of the median training camera
    #[arg(long, default_value_t = 4.0)]
    sky_spacing_px: f64,
    /// Initial opacity of the sky Gaussians
    #[arg(long, default_value_t = 0.5)]
    sky_opacity: f32,
    /// At most this many sky Gaussians
    #[arg(long, default_value_t = 100_000)]
    sky_max_gaussians: usize,
    /// Sky directions no training view sees take the nearest seen sky colour within this angle, in degrees (0: none)
    #[arg(long, default_value_t = 0.0)]
    sky_fill_deg: f64,
    /// Checkpoint every this many iterations (0: never)
    #[arg(long, default_value_t = 500)]
    checkpoint_every: u64,
    /// Progress event every this many iterations
    #[arg(long, default_value_t = 10)]
    progress_every: u64,
    /// Test-view PSNR in the progress every this many iterations (0: only at the end)
    #[arg(long, default_value_t = 0)]
    test_every: u64,
    /// Engine: cpu, wgpu or auto (wgpu on a real GPU, else cpu); the pipeline passes ${engine.backend}
    #[arg(long, default_value = "cpu")]
    backend: String,
    /// refine: block index when not given by the fan-out item
    #[arg(long)]
    block: Option<usize>,
}

fn parse_list(s: &str, what: &str) -> anyhow::Result<Vec<f64>> {
    s.split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(|t| {
            t.parse::<f64>()
                .with_context(|| format!("{what}: '{t}' is not a number"))
        })
        .collect()
}

/// Far beyond any schedule (the paper trains 30k per block); a larger
/// value is a typo.
const MAX_ITERATIONS: u64 = 100_000_000;
const MAX_ITERATIONS_PER_VIEW: f64 = 1_000_000.0;

fn config(p: &TrainParams) -> anyhow::Result<TrainConfig> {
    let mut c = TrainConfig {
        iterations: p.iterations,
        seed: p.seed,
        densify_enabled: p.densify,
        densify_min_interval: p.densify_min_interval,
        opacity_reset_min_interval: p.opacity_reset_min_interval,
        geometry_from: p.geometry_from,
        prune: PruneSchedule {
            fractions: parse_list(&p.prune_at, "prune_at")?,
        },
        ..TrainConfig::default()
    };
    let bg = parse_list(&p.background, "background")?;
    if bg.len() != 3 {
        bail!(
            "background needs three values r,g,b, got '{}'",
            p.background
        );
    }
    c.background = [bg[0] as f32, bg[1] as f32, bg[2] as f32];
    let o = &mut c.optim;
    o.position_lr_init = p.position_lr_init;
    o.position_lr_final = p.position_lr_final;
    o.sh_dc_lr = p.sh_dc_lr;
    o.sh_rest_divisor = p.sh_rest_divisor;
    o.opacity_lr = p.opacity_lr;
    o.scaling_lr = p.scaling_lr;
    o.rotation_lr = p.rotation_lr;
    o.sh_degree_interval = p.sh_degree_interval;
    let d = &mut c.densify;
    d.grad_threshold = p.densify_grad_threshold;
    d.percent_dense = p.percent_dense;
    d.min_opacity = p.min_opacity;
    d.max_gaussians = p.max_gaussians;
    let l = &mut c.loss;
    l.lambda_dssim = p.lambda_dssim;
    l.normal = p.w_normal;
    l.dnormal = p.w_dnormal;
    l.inv_depth = p.w_inv_depth;
    l.flatten = p.w_flatten;
    l.min_alpha = p.geometry_min_alpha;
    l.confidence = Confidence {
        gamma: p.confidence_gamma,
        tau: p.confidence_tau,
        enabled: p.confidence,
    };
    if !(1..=MAX_ITERATIONS).contains(&p.iterations) {
        bail!(
            "iterations = {} is outside 1..={MAX_ITERATIONS}",
            p.iterations
        );
    }
    if !(0.0..=MAX_ITERATIONS_PER_VIEW).contains(&p.iterations_per_view) {
        bail!(
            "iterations_per_view = {} is outside 0..={MAX_ITERATIONS_PER_VIEW}",
            p.iterations_per_view
        );
    }
    Ok(c)
}

/// Whether to add sky Gaussians, from the `sky` param and the priors.
fn sky_wanted(mode: &str, train: &[TrainView]) -> anyhow::Result<(bool, String)> {
    let share = sky::sky_share(train);
    let seen = match share {
        Some(f) => format!("the depth priors call {:.1} % of the pixels sky", 100.0 * f),
        None => "no depth priors".to_string(),
    };
    Ok(match mode {
        "on" => (true, format!("sky=on ({seen})")),
        "off" => (false, format!("sky=off ({seen})")),
        // 0.5 %: a few stray invalid prior pixels are not a sky.
        "auto" => (
            share.is_some_and(|f| f > 0.005),
            format!("sky=auto: {seen}"),
        ),
        other => bail!("unknown sky mode '{other}'; use auto, on or off"),
    })
}

/// Aborts the process right after iteration `URBANGS_TRAIN_ABORT_AT` (and
/// its checkpoint, if one is due), like a kill at that point: the resume
/// tests use it to interrupt a run at exact, repeatable iterations.
fn abort_at() -> Option<u64> {
    std::env::var("URBANGS_TRAIN_ABORT_AT").ok()?.parse().ok()
}

/// Training views (+ priors) of the scene, restricted to `names` if given.
fn load_views(
    scene: &Scene,
    priors: Option<&PriorsArtifact>,
    split: Split,
    names: Option<&[String]>,
) -> anyhow::Result<Vec<TrainView>> {
    let mut out = Vec::new();
    for i in scene.split_indices(split) {
        let v = &scene.views()[i];
        if names.is_some_and(|n| !n.contains(&v.name)) {
            continue;
        }
        let image = scene.load_image(i)?;
        let (w, h) = (image.width, image.height);
        let mask = scene
            .load_mask(i)?
            .map(|m| m.data.iter().map(|&x| x >= 0.5).collect::<Vec<bool>>());
        let (mut prior_normal, mut prior_inv_depth) = (None, None);
        if split == Split::Train
            && let Some(pr) = priors
            && let Some(pv) = pr.load_view(&v.name)?
        {
            let check = |img: &ImageF32, what: &str| -> anyhow::Result<()> {
                if (img.width, img.height) != (w, h) {
                    bail!(
                        "the {what} prior of view '{}' is {}x{}, the image {w}x{h}; rerun align-priors on this scene",
                        v.name,
                        img.width,
                        img.height
                    );
                }
                Ok(())
            };
            if let Some(d) = pv.depth {
                check(&d, "depth")?;
                let inv = d
                    .data
                    .iter()
                    .zip(&pv.depth_valid)
                    .map(|(&z, &ok)| if ok && z > 0.0 { 1.0 / z } else { 0.0 })
                    .collect();
                prior_inv_depth = Some(ImageF32::from_vec(w, h, 1, inv));
            }
            if let Some(n) = pv.normal {
                check(&n, "normal")?;
                prior_normal = Some(n);
            }
        }
        out.push(TrainView {
            name: v.name.clone(),
            camera: v.camera,
            image,
            mask,
            prior_normal,
            prior_inv_depth,
        });
    }
    Ok(out)
}

/// Mean PSNR and SSIM (3DGS convention) of `model` over `views`.
fn evaluate<R: Rasterizer>(
    raster: &R,
    model: &Gaussians,
    views: &[TrainView],
    bg: [f32; 3],
) -> anyhow::Result<(f64, f64)> {
    if views.is_empty() {
        return Ok((f64::NAN, f64::NAN));
    }
    let opts = RenderOptions {
        background: bg,
        ..RenderOptions::default()
    };
    let (mut psnr, mut s) = (0.0, 0.0);
    for v in views {
        let (mut out, _) = raster.forward(model, &v.camera, &opts)?;
        out.rgb.data.iter_mut().for_each(|x| *x = x.clamp(0.0, 1.0));
        let mse = out
            .rgb
            .data
            .iter()
            .zip(&v.image.data)
            .map(|(a, b)| ((a - b) as f64).powi(2))
            .sum::<f64>()
            / out.rgb.data.len() as f64;
        psnr += -10.0 * mse.max(1e-12).log10();
        s += ssim(&out.rgb, &v.image, SsimConvention::ZeroPadSame)?;
    }
    let n = views.len() as f64;
    Ok((psnr / n, s / n))
}

/// Peak resident set size of this process in bytes (Linux `VmHWM`).
fn peak_rss_bytes() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// Writes `bytes` to `path` atomically (temp file + rename), so a killed
/// run never leaves a torn checkpoint.
fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let tmp = checkpoint_tmp(path);
    let written = std::fs::write(&tmp, bytes)
        .with_context(|| format!("writing {}", tmp.display()))
        .and_then(|()| {
            std::fs::rename(&tmp, path).with_context(|| format!("renaming into {}", path.display()))
        });
    if written.is_err() {
        // A disk-full write leaves a torn file; the checkpoint it would have
        // replaced is still whole.
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

/// Where a checkpoint is written before it is renamed into place.
fn checkpoint_tmp(path: &Path) -> PathBuf {
    path.with_extension("tmp")
}

struct Train;

impl Stage for Train {
    const NAME: &'static str = "train";
    const ABOUT: &'static str = "Train 3D Gaussians with the UrbanGS Depth-Consistent D-Normal regulariser (coarse: global model; refine: one partition block), resumable from the work directory";
    const INPUTS: &'static [InputDecl] = &[
        InputDecl {
            name: "scene",
            help: "Scene artifact (colmap-import)",
            required: true,
        },
        InputDecl {
            name: "priors",
            help: "Aligned monocular priors (align-priors); without it L_n and L_id are off and L_dn is self-supervised",
            required: false,
        },
        InputDecl {
            name: "model",
            help: "Starting model (refine: the coarse/pruned model)",
            required: false,
        },
        InputDecl {
            name: "plan",
            help: "Partition plan (refine); without it the block is everything",
            required: false,
        },
    ];
    const OUTPUT_KIND: &'static str = KIND;
    const OUTPUT_SCHEMA: u32 = SCHEMA_VERSION;
    type Params = TrainParams;

    fn validate(p: &TrainParams) -> anyhow::Result<()> {
        config(p).map(drop)
    }

    fn run(ctx: &mut StageContext, p: &TrainParams) -> anyhow::Result<()> {
        let started = Instant::now();
        let mut cfg = config(p)?;
        let refine = match p.mode.as_str() {
            "coarse" => false,
            "refine" => true,
            other => bail!("unknown mode '{other}'; use coarse or refine"),
        };
        let backend: Backend = p.backend.parse().map_err(anyhow::Error::msg)?;
        let raster = AnyRasterizer::open(backend, ctx.device()).map_err(anyhow::Error::msg)?;
        ctx.events.info(format!("engine: {}", raster.describe()));
        let scene_dir = ctx.input("scene")?.to_owned();
        let scene = Scene::read(&scene_dir)
            .with_context(|| format!("reading the scene artifact {}", scene_dir.display()))?;
        let priors = if ctx.has_input("priors") {
            let dir = ctx.input("priors")?;
            let priors = PriorsArtifact::open(dir)
                .with_context(|| format!("reading priors {}", dir.display()))?;
            if let Some(why) = &priors.alignment.absent {
                ctx.events.info(format!("priors: {why}"));
            }
            Some(priors)
        } else {
            None
        };

        // Block of a refine run: its views, trainable Gaussians and owner test.
        let mut block_views: Option<Vec<String>> = None;
        let mut start: Option<Gaussians> = None;
        let mut frozen: Option<Vec<bool>> = None;
        let mut block: Option<(Plan, usize)> = None;
        if refine || ctx.has_input("model") {
            let dir = ctx
                .input("model")
                .context("mode=refine needs the model input")?;
            start = Some(
                read_model(dir)
                    .with_context(|| format!("reading model {}", dir.display()))?
                    .0,
            );
        }
        if refine && ctx.has_input("plan") {
            let dir = ctx.input("plan")?.to_owned();
            let plan = Plan::read(&dir)?;
            let j = match (ctx.item(), p.block) {
                (Some(item), _) => item.value["block"]
                    .as_u64()
                    .map(|b| b as usize)
                    .context("fan-out item has no 'block' index")?,
                (None, Some(b)) => b,
                (None, None) => bail!("mode=refine with a plan needs a fan-out item or --block"),
            };
            let Some(b) = plan.blocks.get(j) else {
                bail!(
                    "block {j} is not in the plan ({} blocks)",
                    plan.blocks.len()
                );
            };
            block_views = Some(b.views.iter().map(|v| v.name.clone()).collect());
            let members = plan.members(&dir, j)?;
            let model = start.as_ref().expect("read above");
            if members.all().iter().any(|&i| i as usize >= model.len()) {
                bail!(
                    "the plan's block {j} names Gaussians beyond the model's {} (plan and model disagree)",
                    model.len()
                );
            }
            let mut f = vec![true; model.len()];
            for i in members.all() {
                f[i as usize] = false;
            }
            frozen = Some(f);
            block = Some((plan, j));
        }

        let train = load_views(
            &scene,
            priors.as_ref(),
            Split::Train,
            block_views.as_deref(),
        )?;
        let test = load_views(&scene, None, Split::Test, None)?;
        if train.is_empty() {
            bail!("no training views (the scene has no train split, or the block has no views)");
        }
        let with_priors = train
            .iter()
            .filter(|v| v.prior_inv_depth.is_some() || v.prior_normal.is_some())
            .count();
        ctx.events.info(format!(
            "{} training views ({with_priors} with priors), {} test views",
            train.len(),
            test.len()
        ));
        if p.iterations_per_view > 0.0 {
            cfg.iterations = ((p.iterations_per_view * train.len() as f64).round() as u64).max(1);
            ctx.events.info(format!(
                "{} iterations ({} per view × {} views)",
                cfg.iterations,
                p.iterations_per_view,
                train.len()
            ));
        }

        let cams: Vec<_> = train.iter().map(|v| v.camera).collect();
        let extent = init::scene_extent(&cams);
        // The sky sphere comes from the whole training split, so coarse and
        // every refine block agree on it.
        let scene_cams: Vec<_> = scene
            .split_indices(Split::Train)
            .into_iter()
            .map(|i| scene.views()[i].camera)
            .collect();
        let sphere = SkySphere::around(&scene_cams, &scene.points.xyz, p.sky_radius_factor);
        let given_model = start.is_some();
        let mut model = match start {
            Some(m) => m,
            None if !scene.points.is_empty() => {
                let cols: Vec<[f32; 3]> = scene
                    .points
                    .rgb
                    .iter()
                    .map(|c| c.map(|v| v as f32 / 255.0))
                    .collect();
                init::from_points(&scene.points.xyz, &cols, p.sh_degree)
            }
            None => {
                ctx.events.warn("the scene has no sparse points: random initialisation inside the camera bounds");
                let b = &scene.info.bounds.cameras;
                let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(p.seed);
                init::random_in_box(
                    p.random_init,
                    b.min.map(|v| v as f32),
                    b.max.map(|v| v as f32),
                    p.sh_degree,
                    &mut rng,
                )
            }
        };
        if given_model {
            // A coarse model may carry sky Gaussians: keep density control
            // off their size as the coarse run did.
            let bg = sphere.background();
            if (0..model.len()).any(|i| bg.contains_background(model.mean(i))) {
                cfg.densify.background = Some(bg);
            }
        } else {
            let (want, why) = sky_wanted(&p.sky, &train)?;
            if want {
                let layout = SkyLayout {
                    spacing_px: p.sky_spacing_px,
                    opacity: p.sky_opacity,
                    max_gaussians: p.sky_max_gaussians,
                    fill_deg: p.sky_fill_deg,
                };
                let sky = sky::sky_gaussians(&sphere, &train, &layout, model.sh_degree);
                ctx.events.info(format!(
                    "{why}: {} sky Gaussians on a sphere of radius {:.1} around ({:.2}, {:.2}, {:.2})",
                    sky.len(),
                    sphere.radius,
                    sphere.centre.x,
                    sphere.centre.y,
                    sphere.centre.z
                ));
                model.extend(&sky);
                cfg.densify.background = Some(sphere.background());
            } else {
                ctx.events.info(format!("{why}: no sky Gaussians"));
            }
        }

        // Resume from the work directory when a matching checkpoint exists.
        let inputs_id = serde_json::to_string(&ctx.spec.input_hashes).unwrap_or_default();
        std::fs::create_dir_all(ctx.work_dir())?;
        let ckpt_path: PathBuf = ctx.work_dir().join("checkpoint.bin");
        // A run killed mid-write leaves its torn temporary behind.
        let _ = std::fs::remove_file(checkpoint_tmp(&ckpt_path));
        let mut trainer = match std::fs::read(&ckpt_path) {
            Ok(bytes) => {
                let t =
                    Trainer::resume_with(&cfg, &inputs_id, &bytes, |s| raster.training_engine(s))
                        .with_context(|| format!("resuming from {}", ckpt_path.display()))?;
                ctx.events
                    .info(format!("resuming from iteration {}", t.iteration));
                t
            }
            Err(_) => Trainer::with_engine(
                cfg.clone(),
                raster.training_engine(TrainState::new(cfg.adam, model, frozen))?,
                extent,
            ),
        };

        let method: PruneMethod = p.prune_method.parse()?;
        let mut scorer = ScorePruner::new(method, PruneRule::Fraction(p.prune_fraction));
        // Views with and without priors alternate, so the set of active
        // terms may change every iteration: log each set once, when it first
        // occurs, and how often each ran at the end.
        let mut active_seen: Vec<(String, u64)> = Vec::new();
        let abort_at = abort_at();
        let mut window = (Instant::now(), trainer.iteration);
        while !trainer.done() {
            let r = trainer.step(&train, &mut scorer)?;
            let active = r.active.describe();
            match active_seen.iter_mut().find(|(a, _)| *a == active) {
                Some((_, n)) => *n += 1,
                None => {
                    ctx.events
                        .info(format!("iteration {}: active terms {active}", r.iteration));
                    active_seen.push((active, 1));
                }
            }
            if let Some(n) = r.pruned {
                match &scorer.last_error {
                    Some(e) => ctx.events.warn(format!(
                        "iteration {}: pruning hook ({}) could not score the model, kept every Gaussian: {e}",
                        r.iteration,
                        scorer.name()
                    )),
                    None => ctx.events.info(format!(
                        "iteration {}: pruning hook ({}) removed {n} Gaussians",
                        r.iteration,
                        scorer.name()
                    )),
                }
            }
            if r.iteration % p.progress_every.max(1) == 0 || trainer.done() {
                let dt = window.0.elapsed().as_secs_f64();
                let its = (r.iteration - window.1) as f64 / dt.max(1e-9);
                window = (Instant::now(), r.iteration);
                let mut metrics = vec![
                    ("loss", r.terms.total),
                    ("l1", r.terms.l1),
                    ("ssim", r.terms.ssim),
                    ("normal", r.terms.normal),
                    ("dnormal", r.terms.dnormal),
                    ("inv_depth", r.terms.inv_depth),
                    ("flatten", r.terms.flatten),
                    ("gaussians", r.gaussians as f64),
                    ("it_per_s", its),
                ];
                let psnr;
                if p.test_every > 0 && r.iteration % p.test_every == 0 && !test.is_empty() {
                    psnr = evaluate(&raster, &trainer.state()?.model, &test, cfg.background)?.0;
                    metrics.push(("test_psnr", psnr));
                }
                ctx.events
                    .progress(r.iteration, cfg.iterations, "iterations", &metrics);
            }
            if p.checkpoint_every > 0 && r.iteration % p.checkpoint_every == 0 && !trainer.done() {
                write_atomic(&ckpt_path, &trainer.checkpoint(&inputs_id)?)?;
            }
            if abort_at == Some(r.iteration) {
                ctx.events.warn(format!(
                    "URBANGS_TRAIN_ABORT_AT: aborting after iteration {}",
                    r.iteration
                ));
                std::process::abort();
            }
        }
        if active_seen.len() > 1 {
            let runs: Vec<String> = active_seen
                .iter()
                .map(|(a, n)| format!("{a} ×{n}"))
                .collect();
            ctx.events
                .info(format!("active terms over the run: {}", runs.join("; ")));
        }

        // Outputs: the owned Gaussians (refine) or the whole model.
        let state = trainer.state()?;
        let out_model = match &block {
            Some((plan, j)) => {
                let keep: Vec<usize> = (0..state.model.len())
                    .filter(|&i| {
                        !state.frozen[i]
                            && plan
                                .layout
                                .block_of(glam::Vec3::from_array(state.model.mean(i)).as_dvec3())
                                == *j
                    })
                    .collect();
                state.model.select(&keep)
            }
            None => state.owned_model(),
        };
        let (test_psnr, test_ssim) = evaluate(&raster, &state.model, &test, cfg.background)?;
        let wall = started.elapsed().as_secs_f64();
        let info = json!({
            "mode": p.mode,
            "engine": raster.describe(),
            "iterations": cfg.iterations,
            "block": block.as_ref().map(|b| b.1),
            "test_psnr": test_psnr,
            "test_ssim": test_ssim,
        });
        write_model(ctx.out_dir(), &out_model, info)?;
        ctx.write_timings(&json!({
            "wall_time_s": wall,
            "iterations_per_s": cfg.iterations as f64 / wall,
            "peak_rss_bytes": peak_rss_bytes(),
        }))?;
        let stats = json!({
            "iterations": cfg.iterations,
            "final_gaussians": out_model.len(),
            "trained_gaussians": state.model.len(),
            "test_psnr": test_psnr,
            "test_ssim": test_ssim,
            "test_views": test.len(),
            "train_views": train.len(),
            "views_with_priors": with_priors,
            "config": cfg,
            "loss_curves": trainer.curve,
            "device_transfer_bytes_per_step": trainer.transfer_bytes_per_step(),
        });
        let stats_path = ctx.out_dir().join("train_stats.json");
        std::fs::write(&stats_path, serde_json::to_string_pretty(&stats)?)
            .with_context(|| format!("writing {}", stats_path.display()))?;
        ctx.events.info(format!(
            "done: {} Gaussians, test PSNR {test_psnr:.2} dB, SSIM {test_ssim:.4}, {wall:.1} s",
            out_model.len()
        ));
        let _ = std::fs::remove_file(&ckpt_path);
        Ok(())
    }
}

fn main() -> ExitCode {
    stage_main::<Train>()
}
