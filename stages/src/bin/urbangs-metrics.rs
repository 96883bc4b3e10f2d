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
//! ```
//!
//! With a partition plan wired into `plan`, the same renders also give the
//! seamlessness check (`urbangs_engine::partition::seams`): PSNR in a band
//! along the projected block boundaries vs away from them, in
//! `metrics.json` under `seams`. It lives here rather than in the merge
//! stage because this stage already renders every test view against its
//! reference, and the report reads its output. With a `reference` model as
//! well (the pipeline wires the pruned coarse model the blocks started
//! from), the same band and away pixels are scored on it too, so a band that
//! is hard for any model is not mistaken for a seam.
//!
//! Anything that cannot be measured (no LPIPS weights, no GT geometry, no
//! mesh) is `null` with the reason in `notes`, never a made-up 0.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, anyhow, bail};
use serde::{Deserialize, Serialize};
use urbangs_artifacts::lpips_weights::{BUILT_IN_NAME, built_in_alex_lpips, load_alex_lpips};
use urbangs_artifacts::metrics::{self, BandAway, Metrics, SeamView, Seams, ViewMetrics};
use urbangs_artifacts::model::{GAUSSIANS_FILE, load_any, read_model, require_gaussians};
use urbangs_artifacts::npy;
use urbangs_artifacts::partition_plan::Plan;
use urbangs_artifacts::ply_mesh::{read_ply_mesh, read_ply_points};
use urbangs_artifacts::protocol::Event;
use urbangs_artifacts::scene::{Scene, Split};
use urbangs_engine::image::ImageF32;
use urbangs_engine::metrics::geometry::{
    CropVolume, GeometryEvalOptions, Point, evaluate_mesh, mean_nn_distance,
};
use urbangs_engine::metrics::icp::IcpOptions;
use urbangs_engine::metrics::image::view_scores;
use urbangs_engine::metrics::lpips::AlexLpips;
use urbangs_engine::partition::seams::{SeamOptions, pixel_blocks, seam_score};
use urbangs_engine::raster::{CpuRasterizer, Rasterizer, RenderOptions, RenderOutputs};
use urbangs_stages::images::parse_rgb;
use urbangs_stages::{InputDecl, Stage, StageContext, stage_main};

/// Where the LPIPS weights are looked for when `lpips_weights` is not given.
const LPIPS_ENV: &str = "URBANGS_LPIPS_WEIGHTS";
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
    #[arg(long, env = LPIPS_ENV)]
    lpips_weights: Option<PathBuf>,
    /// Geometry threshold dTau in scene units (default: 1.5 × mean NN spacing of the cropped GT)
    #[arg(long)]
    dtau: Option<f64>,
    /// Crop box for the geometry scores in the scene (COLMAP) frame: --crop=minx,miny,minz,maxx,maxy,maxz
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    crop: Option<Vec<f64>>,
    /// Refine the mesh's registration to the GT with point-to-point ICP (with scale) before scoring
    #[arg(long, default_value_t = false, action = clap::ArgAction::Set)]
    icp: bool,
    /// ICP pairs farther apart than this many dTau are ignored
    #[arg(long, default_value_t = 10.0)]
    icp_max_correspondence: f64,
    /// Background colour the model is rendered over, r,g,b in [0, 1] (as in training)
    #[arg(long, default_value = "0,0,0")]
    background: String,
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
    const ABOUT: &'static str = "Score a model on the test views (PSNR, SSIM, LPIPS) and its mesh against the GT points (precision, recall, F1)";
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
        let background = parse_rgb(&p.background)?;
        let crop = parse_crop(p.crop.as_deref())?;
        let model_dir = ctx.input("model")?.to_path_buf();
        let scene = Scene::read(ctx.input("scene")?)?;
        let gaussians = load_any(&model_dir)
            .with_context(|| format!("reading the model {}", model_dir.display()))?;
        require_gaussians(&gaussians, &model_dir)?;
        let mut notes = Vec::new();
        let lpips = lpips_network(p, &mut notes)?;
        if let Some((source, _)) = &lpips {
            ctx.events.info(format!("LPIPS(alex): {source}"));
        }

        let plan = if ctx.has_input("plan") {
            if p.seam_band.is_nan() || p.seam_band <= 0.0 || p.seam_band >= 0.5 {
                bail!(
                    "seam_band {} must be a fraction of the image width in (0, 0.5)",
                    p.seam_band
                );
            }
            Some(Plan::read(ctx.input("plan")?)?)
        } else {
            None
        };
        let reference_model = match (&plan, ctx.has_input("reference")) {
            (Some(_), true) => {
                let dir = ctx.input("reference")?;
                Some(
                    read_model(dir)
                        .with_context(|| format!("reading the reference model {}", dir.display()))?
                        .0,
                )
            }
            (None, true) => {
                ctx.events.warn(
                    "a reference model without a plan has nothing to be compared on; ignored",
                );
                None
            }
            _ => None,
        };
        let mut seams = plan.as_ref().map(|_| Seams {
            band_fraction: p.seam_band,
            ..Default::default()
        });
        let mut depth_sources = std::collections::BTreeSet::new();
        let test = scene.split_indices(Split::Test);
        if test.is_empty() {
            bail!(
                "scene {} has no test views; re-import it with a test split (llffhold or a split file)",
                scene.dir.display()
            );
        }
        let out = ctx.out_dir().to_path_buf();
        if p.save_renders {
            std::fs::create_dir_all(out.join(RENDERS_DIR))?;
        }
        let opts = RenderOptions {
            background,
            ..Default::default()
        };
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(ctx.threads())
            .build()?;
        let net = lpips.as_ref().map(|(_, n)| n);
        let mut views = Vec::with_capacity(test.len());
        for (done, &v) in test.iter().enumerate() {
            let view = &scene.views()[v];
            let reference = scene.load_image(v)?;
            let (outputs, scores) = pool
                .install(|| -> anyhow::Result<_> {
                    let (r, _) = CpuRasterizer
                        .forward(&gaussians, &view.camera, &opts)
                        .map_err(|e| anyhow!("{e}"))?;
                    let s = view_scores(&r.rgb, &reference, net).map_err(anyhow::Error::msg)?;
                    Ok((r, s))
                })
                .with_context(|| format!("scoring test view '{}'", view.name))?;
            if let (Some(plan), Some(seams)) = (&plan, &mut seams) {
                let (depth, source) = surface_depth(&scene, v, &outputs)?;
                depth_sources.insert(source);
                let blocks = pixel_blocks(&plan.layout, &view.camera, &depth);
                let o = SeamOptions::for_width(outputs.rgb.width, p.seam_band);
                let score = |rgb: &_| {
                    seam_score(rgb, &reference, &blocks, &o)
                        .map_err(anyhow::Error::msg)
                        .with_context(|| format!("seam check of test view '{}'", view.name))
                };
                match score(&outputs.rgb)? {
                    Some(s) => {
                        // The reference's band and away masks are the same
                        // pixels: they depend only on `blocks`.
                        let on_reference = match &reference_model {
                            Some(model) => {
                                let (r, _) = pool
                                    .install(|| CpuRasterizer.forward(model, &view.camera, &opts))
                                    .map_err(|e| {
                                        anyhow!(
                                            "rendering the reference model for '{}': {e}",
                                            view.name
                                        )
                                    })?;
                                score(&r.rgb)?.map(|r| BandAway {
                                    psnr_band: r.psnr_band,
                                    psnr_away: r.psnr_away,
                                })
                            }
                            None => None,
                        };
                        seams.views.push(SeamView {
                            name: view.name.clone(),
                            band_pixels: s.band_pixels as u64,
                            away_pixels: s.away_pixels as u64,
                            psnr_band: s.psnr_band,
                            psnr_away: s.psnr_away,
                            reference: on_reference,
                        })
                    }
                    None => seams.not_straddling.push(view.name.clone()),
                }
            }
            let render = outputs.rgb;
            if p.save_renders {
                save_side_by_side(
                    &render,
                    &reference,
                    &out.join(RENDERS_DIR).join(format!("{}.png", view.stem())),
                )?;
            }
            let mut shown = vec![
                ("psnr".to_string(), scores.psnr),
                ("ssim".into(), scores.ssim),
            ];
            if let Some(l) = scores.lpips {
                shown.push(("lpips".into(), l));
            }
            ctx.events.emit(&Event::Progress {
                done: done as u64 + 1,
                total: test.len() as u64,
                msg: view.name.clone(),
                // JSON has no infinity (a perfect view's PSNR).
                metrics: shown.into_iter().filter(|(_, x)| x.is_finite()).collect(),
            });
            views.push(ViewMetrics {
                name: view.name.clone(),
                psnr: Some(scores.psnr),
                ssim: Some(scores.ssim),
                lpips: scores.lpips,
            });
        }

        let mut m = Metrics::from_views(views);
        m.notes.append(&mut notes);
        m.num_gaussians = Some(gaussians.len() as u64);
        // The model's size on disk: the authoritative file of an artifact,
        // or the file the user passed.
        let model_file = if model_dir.is_dir() {
            model_dir.join(GAUSSIANS_FILE)
        } else {
            model_dir.clone()
        };
        m.model_bytes = Some(
            std::fs::metadata(&model_file)
                .with_context(|| format!("measuring {}", model_file.display()))?
                .len(),
        );
        geometry(ctx, &scene, crop, p, &mut m)?;
        if let Some(mut s) = seams {
            s.depth = depth_sources.into_iter().collect::<Vec<_>>().join("+");
            let s = s.summarise();
            ctx.events.info(format!(
                "seams: {} of {} test views straddle a block boundary; PSNR band {} vs away {}{}",
                s.views.len(),
                test.len(),
                show(s.psnr_band),
                show(s.psnr_away),
                match (s.reference, s.excess_deficit()) {
                    (Some(r), Some(d)) => format!(
                        "; the reference model on the same pixels: band {} vs away {} (excess band deficit {d:+.2} dB)",
                        show(Some(r.psnr_band)),
                        show(Some(r.psnr_away))
                    ),
                    _ => String::new(),
                }
            ));
            if s.views.is_empty() {
                m.notes.push(
                    "seams: no test view straddles a block boundary (band or away region under 1 % of the view)"
                        .into(),
                );
            }
            m.seams = Some(s);
        }
        ctx.events.info(format!(
            "{} test views: PSNR {} SSIM {} LPIPS {}; P {} R {} F1 {}",
            m.views.len(),
            show(m.psnr),
            show(m.ssim),
            show(m.lpips),
            show(m.precision),
            show(m.recall),
            show(m.f1)
        ));
        let label = scene
            .dir
            .file_name()
            .map_or_else(|| "scene".into(), |n| n.to_string_lossy().into_owned());
        m.write(&out, &label)
            .with_context(|| format!("writing the metrics into {}", out.display()))?;
        Ok(())
    }
}

/// Z-depth of every pixel for placing its surface point in a block: the
/// scene's GT depth map when it has one at the render's size (independent
/// of the model being judged), else the rendered depth where the model is
/// opaque enough (accumulated opacity ≥ 0.5) to have a surface.
fn surface_depth(
    scene: &Scene,
    v: usize,
    r: &RenderOutputs,
) -> anyhow::Result<(ImageF32, &'static str)> {
    let (w, h) = (r.depth.width, r.depth.height);
    if let Some(rel) = &scene.views()[v].gt_depth {
        let path = scene.dir.join(rel);
        let a = npy::read_f32(&path)
            .with_context(|| format!("reading the GT depth {}", path.display()))?;
        if a.data.len() == w * h && a.shape.first() == Some(&h) && a.shape.get(1) == Some(&w) {
            return Ok((ImageF32::from_vec(w, h, 1, a.data), "gt"));
        }
    }
    let mut d = r.depth.clone();
    for (x, &a) in d.data.iter_mut().zip(&r.alpha.data) {
        if a < 0.5 {
            *x = 0.0;
        }
    }
    Ok((d, "rendered"))
}

fn show(v: Option<f64>) -> String {
    v.map_or_else(|| "—".into(), |x| format!("{x:.4}"))
}

/// The LPIPS network and where its weights came from: `lpips_weights`
/// (which defaults to `$URBANGS_LPIPS_WEIGHTS`), else the built-in weights;
/// none when `lpips` is off. A path that is given but unreadable is an
/// error: the user asked for those weights.
fn lpips_network(
    p: &MetricsParams,
    notes: &mut Vec<String>,
) -> anyhow::Result<Option<(String, AlexLpips)>> {
    if !p.lpips {
        notes.push("lpips: absent, turned off (lpips=false)".into());
        return Ok(None);
    }
    match p
        .lpips_weights
        .as_deref()
        .filter(|p| !p.as_os_str().is_empty())
    {
        Some(path) => {
            let net = load_alex_lpips(path).with_context(|| {
                format!(
                    "loading the LPIPS weights {} (lpips_weights or {LPIPS_ENV})",
                    path.display()
                )
            })?;
            Ok(Some((path.display().to_string(), net)))
        }
        None => Ok(Some((BUILT_IN_NAME.to_owned(), built_in_alex_lpips()?))),
    }
}

/// Precision / recall / F1 of the mesh against the scene's GT points, or
/// notes saying why they are absent.
fn geometry(
    ctx: &StageContext,
    scene: &Scene,
    crop: Option<CropVolume>,
    p: &MetricsParams,
    m: &mut Metrics,
) -> anyhow::Result<()> {
    let gt_rel = scene.info.gt.as_ref().and_then(|g| g.points.as_ref());
    let (Some(gt_rel), true) = (gt_rel, ctx.has_input("mesh")) else {
        let why = match (gt_rel.is_some(), ctx.has_input("mesh")) {
            (false, false) => "the scene has no GT points and no mesh was given",
            (false, true) => "the scene has no GT points",
            _ => "no mesh was given (wire the mesh stage into the 'mesh' input)",
        };
        m.notes.push(format!("precision/recall/f1: absent, {why}"));
        return Ok(());
    };
    let gt_info = scene.info.gt.as_ref().expect("checked above");
    let gt_path = scene.dir.join(gt_rel);
    let gt: Vec<Point> = read_ply_points(&gt_path)
        .with_context(|| format!("reading the GT points {}", gt_path.display()))?
        .iter()
        .map(|q| transform(&gt_info.transform, q))
        .collect();
    let mesh_path = ctx.input("mesh")?.join(urbangs_artifacts::mesh::PLY_FILE);
    let mesh = read_ply_mesh(&mesh_path)
        .with_context(|| format!("reading the mesh {}", mesh_path.display()))?;
    let mut opts = GeometryEvalOptions {
        dtau: p.dtau,
        crop,
        ..Default::default()
    };
    if p.icp {
        // ICP needs its correspondence radius up front, so fix dTau the way
        // evaluate_mesh would (on the cropped GT) and pass it explicitly.
        let dtau = match p.dtau {
            Some(t) => t,
            None => {
                let cropped = match &opts.crop {
                    Some(c) => c.crop(&gt),
                    None => gt.clone(),
                };
                1.5 * mean_nn_distance(&cropped).context("the GT points (for dTau)")?
            }
        };
        opts.dtau = Some(dtau);
        opts.icp = Some(IcpOptions::new(p.icp_max_correspondence * dtau));
    }
    ctx.events.info(format!(
        "geometry: {} mesh vertices / {} triangles against {} GT points ({})",
        mesh.positions.len(),
        mesh.triangles.len(),
        gt.len(),
        gt_info.source
    ));
    let r = evaluate_mesh(&mesh, &gt, &opts).with_context(|| {
        format!(
            "scoring {} against {}",
            mesh_path.display(),
            gt_path.display()
        )
    })?;
    m.precision = Some(r.precision);
    m.recall = Some(r.recall);
    m.f1 = Some(r.f1);
    m.dtau = Some(r.dtau);
    if let Some(s) = r.icp {
        m.notes.push(format!(
            "icp: mesh aligned to the GT with scale {:.6}, translation {:?}",
            s.scale, s.translation
        ));
    }
    Ok(())
}

/// Row-major homogeneous transform of a GT point into the scene frame.
fn transform(t: &[[f64; 4]; 4], q: &Point) -> Point {
    let row = |r: &[f64; 4]| r[0] * q[0] + r[1] * q[1] + r[2] * q[2] + r[3];
    let w = row(&t[3]);
    [row(&t[0]) / w, row(&t[1]) / w, row(&t[2]) / w]
}

fn parse_crop(v: Option<&[f64]>) -> anyhow::Result<Option<CropVolume>> {
    let Some(v) = v else { return Ok(None) };
    if v.len() != 6 {
        bail!(
            "crop needs 6 numbers (minx,miny,minz,maxx,maxy,maxz), got {}",
            v.len()
        );
    }
    let c = CropVolume::Aabb {
        min: [v[0], v[1], v[2]],
        max: [v[3], v[4], v[5]],
    };
    c.validate().map_err(|e| anyhow!("crop: {e}"))?;
    Ok(Some(c))
}

/// `render | reference` as one 8-bit PNG, for eyeballing the scores.
fn save_side_by_side(render: &ImageF32, reference: &ImageF32, path: &Path) -> anyhow::Result<()> {
    let (w, h) = (render.width, render.height);
    let q = |v: f32| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
    let mut rgb = Vec::with_capacity(2 * w * h * 3);
    for y in 0..h {
        for img in [render, reference] {
            let row = &img.data[y * w * 3..(y + 1) * w * 3];
            rgb.extend(row.iter().map(|&v| q(v)));
        }
    }
    image::RgbImage::from_raw(2 * w as u32, h as u32, rgb)
        .expect("buffer matches its size")
        .save(path)
        .with_context(|| format!("writing {}", path.display()))
}

fn main() -> ExitCode {
    stage_main::<MetricsStage>()
}
