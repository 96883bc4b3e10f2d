//! `urbangs-align-priors`: monocular depth and normal maps → the `priors`
//! artifact (metric z-depth aligned per view to the SfM points, normals in
//! the engine's camera frame, both at training resolution).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use urbangs_artifacts::priors::build::{BuildOptions, build};
use urbangs_artifacts::priors::{KIND, SCHEMA_VERSION};
use urbangs_artifacts::scene::Scene;
use urbangs_engine::priors::align::AlignParams;
use urbangs_engine::priors::convention::{DepthKind, NormalFrame, NormalOrientation};
use urbangs_stages::{InputDecl, Stage, StageContext, stage_main};

#[derive(clap::Args, Serialize, Deserialize, Clone, Debug)]
struct Params {
    /// Folder of depth priors, one file per image stem (.npy, .png, .pfm).
    /// Default: `priors/depth` of the dataset input, else of the dataset the
    /// scene was imported from.
    #[arg(long)]
    depth_dir: Option<String>,
    /// Folder of normal priors (.npy H×W×3, RGB .png encoding (n+1)/2, .pfm).
    /// Default: `priors/normal` as for depth.
    #[arg(long)]
    normal_dir: Option<String>,
    /// What the depth values are: inverse-relative (Depth-Anything-V2),
    /// relative (affine-invariant depth) or metric.
    #[arg(long, default_value_t = DepthKind::InverseRelative)]
    depth_kind: DepthKind,
    /// Camera frame of the normal maps: opencv (x right, y down, z forward)
    /// or opengl (x right, y up, z backward).
    #[arg(long, default_value_t = NormalFrame::Opencv)]
    normal_frame: NormalFrame,
    /// Whether the normals point towards or away from the camera.
    #[arg(long, default_value_t = NormalOrientation::Towards)]
    normal_orientation: NormalOrientation,
    /// Use only SfM points with a reprojection error below this (pixels);
    /// 0 uses all of them.
    #[arg(long, default_value_t = 1.5)]
    max_reprojection_error: f64,
    #[command(flatten)]
    #[serde(flatten)]
    align: AlignParams,
    /// Views with a scale below this × the median scale get no depth prior.
    #[arg(long, default_value_t = 0.2)]
    min_scale_ratio: f64,
    /// Views with a scale above this × the median scale get no depth prior.
    #[arg(long, default_value_t = 5.0)]
    max_scale_ratio: f64,
}

struct AlignPriors;

/// The folder for one prior kind: the param, else `priors/<sub>` of the
/// dataset input, else of the scene's dataset; `None` if none exists.
fn resolve_dir(
    given: &Option<String>,
    dataset: Option<&Path>,
    scene: &Scene,
    sub: &str,
) -> anyhow::Result<Option<PathBuf>> {
    if let Some(d) = given {
        let p = PathBuf::from(d);
        if !p.is_dir() {
            bail!("--{sub}-dir {}: no such folder", p.display());
        }
        return Ok(Some(p));
    }
    let candidates = [
        dataset.map(|d| d.join("priors").join(sub)),
        scene.dataset_priors_dir().map(|d| d.join(sub)),
    ];
    Ok(candidates.into_iter().flatten().find(|p| p.is_dir()))
}

impl Stage for AlignPriors {
    const NAME: &'static str = "align-priors";
    const ABOUT: &'static str = "Read monocular depth/normal priors, align depth scale and shift per view to the SfM points, and write the priors artifact (one that says none exist when the dataset has no prior maps)";
    const INPUTS: &'static [InputDecl] = &[
        InputDecl {
            name: "scene",
            help: "the scene artifact (views, cameras, SfM points and correspondences)",
            required: true,
        },
        InputDecl {
            name: "dataset",
            help: "dataset folder whose priors/depth and priors/normal hold the maps",
            required: false,
        },
    ];
    const OUTPUT_KIND: &'static str = KIND;
    const OUTPUT_SCHEMA: u32 = SCHEMA_VERSION;
    type Params = Params;

    fn run(ctx: &mut StageContext, p: &Params) -> anyhow::Result<()> {
        let scene_dir = ctx.input("scene")?.to_owned();
        let scene = Scene::read(&scene_dir)
            .with_context(|| format!("reading the scene artifact {}", scene_dir.display()))?;
        let dataset = if ctx.has_input("dataset") {
            Some(ctx.input("dataset")?.to_owned())
        } else {
            None
        };
        let depth_dir = resolve_dir(&p.depth_dir, dataset.as_deref(), &scene, "depth")?;
        let normal_dir = resolve_dir(&p.normal_dir, dataset.as_deref(), &scene, "normal")?;
        let none = depth_dir.is_none() && normal_dir.is_none();
        for (what, d) in [("depth", &depth_dir), ("normal", &normal_dir)] {
            match d {
                Some(d) => ctx
                    .events
                    .info(format!("{what} priors from {}", d.display())),
                None if none => {}
                None => ctx
                    .events
                    .warn(format!("no {what} priors: views go without")),
            }
        }
        let opts = BuildOptions {
            depth_dir,
            normal_dir,
            depth_kind: p.depth_kind,
            normal_frame: p.normal_frame,
            normal_orientation: p.normal_orientation,
            align: p.align.clone(),
            max_reprojection_error: p.max_reprojection_error,
            scale_ratio: [p.min_scale_ratio, p.max_scale_ratio],
        };
        let events = &ctx.events;
        let a = build(&scene, &opts, ctx.out_dir(), &|done, total| {
            events.progress(done as u64, total as u64, "views", &[]);
        })?;
        if let Some(why) = &a.absent {
            ctx.events.warn(format!(
                "{why}. To add priors, put Depth-Anything-V2 / DSINE maps in priors/depth and priors/normal (docs: monocular priors)"
            ));
        }
        for d in &a.dropped {
            ctx.events
                .warn(format!("{}: no depth prior: {}", d.name, d.message));
        }
        let away: Vec<&str> = a
            .views
            .iter()
            .filter(|v| v.normals_facing_away.is_some_and(|f| f > 0.5))
            .map(|v| v.name.as_str())
            .collect();
        if !away.is_empty() {
            ctx.events.warn(format!(
                "{} views have most normals pointing away from the camera (first: {}); check --normal-frame / --normal-orientation",
                away.len(),
                away[0]
            ));
        }
        ctx.events.info(format!(
            "{} views: {} with depth, {} with normals, {} depth priors dropped, {} missing",
            a.views_total,
            a.views_with_depth,
            a.views_with_normal,
            a.dropped.len() - a.missing_depth.len(),
            a.missing_depth.len()
        ));
        Ok(())
    }
}

fn main() -> ExitCode {
    stage_main::<AlignPriors>()
}
