//! `urbangs-colmap-import`: a dataset on disk (COLMAP, Mill-19,
//! UrbanScene3D, GauU-Scene layouts) → the `scene` artifact. The work is in
//! `urbangs_artifacts::scene::import`; this binary maps parameters.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use urbangs_artifacts::scene::dataset::{DatasetKind, LayoutOptions, SplitRule};
use urbangs_artifacts::scene::import::{ImportOptions, Resolution, import_scene};
use urbangs_artifacts::scene::{KIND, SCHEMA_VERSION};
use urbangs_stages::{InputDecl, Stage, StageContext, stage_main};

#[derive(clap::Args, Serialize, Deserialize, Clone, Debug)]
struct ImportParams {
    /// Dataset layout: colmap, mill19, urbanscene3d or gauu
    #[arg(long, default_value = "colmap")]
    kind: String,
    /// Dataset folder, when no `dataset` input is wired
    #[arg(long)]
    path: Option<String>,
    /// -1: downscale images wider than 1600 px to 1600 px; else a downscale factor (4, 3.4175)
    #[arg(long, default_value_t = -1.0, allow_negative_numbers = true)]
    resolution: f64,
    /// Target image width in pixels (overrides `resolution`)
    #[arg(long)]
    width: Option<u32>,
    /// Test split: auto (llff for colmap/gauu, val/ for mill19/urbanscene3d), llff, ratio, list, none
    #[arg(long, default_value = "auto")]
    split: String,
    /// `split=llff`: every N-th image by name is test
    #[arg(long, default_value_t = 8)]
    llffhold: usize,
    /// `split=ratio`: CityGaussian's eval_ratio (step = N / ceil(ratio N), by COLMAP id)
    #[arg(long, default_value_t = 0.1)]
    eval_ratio: f64,
    /// `split=list`: file naming the test images, one per line
    #[arg(long)]
    split_file: Option<String>,
    /// Images folder name inside the dataset (default: images, or GauU-Scene's images_<f>)
    #[arg(long)]
    images: Option<String>,
    /// Masks folder (same names as the images, white = keep)
    #[arg(long)]
    masks: Option<String>,
    /// GauU-Scene: the LiDAR .ply (default: the only .ply in the dataset folder)
    #[arg(long)]
    gt_ply: Option<String>,
}

fn split_rule(p: &ImportParams) -> anyhow::Result<Option<SplitRule>> {
    Ok(match p.split.as_str() {
        "auto" => None,
        "llff" => Some(SplitRule::Llff { hold: p.llffhold }),
        "ratio" => Some(SplitRule::Ratio {
            ratio: p.eval_ratio,
        }),
        "list" => match &p.split_file {
            Some(f) => Some(SplitRule::List { file: f.into() }),
            None => bail!("split=list needs split_file (one test image name per line)"),
        },
        "none" => Some(SplitRule::None),
        other => bail!("unknown split '{other}'; use auto, llff, ratio, list or none"),
    })
}

struct ColmapImport;

impl Stage for ColmapImport {
    const NAME: &'static str = "colmap-import";
    const ABOUT: &'static str = "Import a COLMAP-based dataset (colmap, mill19, urbanscene3d, gauu layouts) into a scene artifact: undistorted, resized images, sparse points and per-view correspondences";
    const INPUTS: &'static [InputDecl] = &[InputDecl {
        name: "dataset",
        help: "Dataset folder (or the synthetic city's artifact)",
        required: false,
    }];
    const OUTPUT_KIND: &'static str = KIND;
    const OUTPUT_SCHEMA: u32 = SCHEMA_VERSION;
    type Params = ImportParams;

    fn validate(p: &ImportParams) -> anyhow::Result<()> {
        // What can be refused before a dataset is opened: a dry run or the
        // pipeline's check of every stage says it before anything runs.
        DatasetKind::parse(&p.kind)?;
        split_rule(p)?;
        Resolution::from_params(p.resolution, p.width)?;
        Ok(())
    }

    fn run(ctx: &mut StageContext, p: &ImportParams) -> anyhow::Result<()> {
        let root: PathBuf = if ctx.has_input("dataset") {
            ctx.input("dataset")?.to_owned()
        } else if let Some(path) = &p.path {
            path.into()
        } else {
            bail!("no dataset: pass --dataset DIR (or set the 'path' parameter)");
        };
        let opts = ImportOptions {
            kind: DatasetKind::parse(&p.kind)?,
            layout: LayoutOptions {
                images: p.images.clone(),
                gt_ply: p.gt_ply.as_ref().map(PathBuf::from),
            },
            split: split_rule(p)?,
            resolution: Resolution::from_params(p.resolution, p.width)?,
            masks: p.masks.as_ref().map(PathBuf::from),
        };
        let events = &ctx.events;
        let progress = |done: u64, total: u64| events.progress(done, total, "images", &[]);
        let summary = import_scene(&root, &opts, ctx.out_dir(), &progress)
            .with_context(|| format!("importing {} as a '{}' dataset", root.display(), p.kind))?;
        ctx.mark_volatile(urbangs_artifacts::scene::SOURCE_FILE);
        for n in &summary.notes {
            ctx.events.info(n);
        }
        for w in &summary.info.warnings {
            ctx.events.warn(w);
        }
        Ok(())
    }
}

fn main() -> ExitCode {
    stage_main::<ColmapImport>()
}
