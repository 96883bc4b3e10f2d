//! `urbangs-sfm`: a folder of photos → a COLMAP dataset (`images/`,
//! `sparse/0/`, `sfm.json`) that `colmap-import` reads as `kind: colmap`.
//! The work is in `urbangs_artifacts::sfm`; this binary maps parameters
//! (named after the COLMAP options they set), reports the outcome and
//! keeps the wall time of each COLMAP phase in the volatile `timings.json`.

use std::collections::BTreeMap;
use std::process::ExitCode;

use anyhow::{Context, anyhow};
use serde::{Deserialize, Serialize};
use urbangs_artifacts::colmap::CameraModel;
use urbangs_artifacts::sfm::colmap_cli::Colmap;
use urbangs_artifacts::sfm::summary::SUMMARY_FILE;
use urbangs_artifacts::sfm::{
    self, CameraMode, KIND, MODEL_DIR, Matcher, SCHEMA_VERSION, SfmOptions, run_sfm,
};
use urbangs_stages::{InputDecl, Stage, StageContext, TIMINGS_FILE, stage_main};

#[derive(clap::Args, Serialize, Deserialize, Clone, Debug)]
struct SfmParams {
    /// Which photos share intrinsics: single (one camera), per_folder (one per folder of photos), per_image
    #[arg(long, default_value = "per_folder")]
    camera: String,
    /// ImageReader.camera_model: SIMPLE_RADIAL, PINHOLE, OPENCV, ... (COLMAP's names)
    #[arg(long, default_value = "SIMPLE_RADIAL")]
    camera_model: String,
    /// SiftExtraction.max_image_size: photos are downscaled to at most this many pixels per side for features
    #[arg(long, default_value_t = 3200)]
    max_image_size: u32,
    /// SiftExtraction.max_num_features per photo
    #[arg(long, default_value_t = 8192)]
    max_num_features: u32,
    /// auto (spatial with GPS EXIF in every photo, else exhaustive up to exhaustive_max_images, else sequential), exhaustive, sequential, spatial
    #[arg(long, default_value = "auto")]
    matcher: String,
    /// `matcher=auto` matches every pair of photos up to this many photos
    #[arg(long, default_value_t = 200)]
    exhaustive_max_images: usize,
    /// SequentialMatching.overlap: neighbours (in name order) each photo is matched with
    #[arg(long, default_value_t = 10)]
    sequential_overlap: usize,
    /// Fail when the kept model holds less than this share of the photos
    #[arg(long, default_value_t = 0.75)]
    min_registered_share: f64,
    /// Further COLMAP options, Section.name=value (ImageReader, SiftExtraction, SiftMatching, the matcher's section, Mapper); repeatable
    #[arg(long = "colmap-option", value_name = "SECTION.NAME=VALUE")]
    colmap_options: Vec<String>,
}

fn options(p: &SfmParams, threads: usize) -> anyhow::Result<SfmOptions> {
    let camera_model = CameraModel::from_name(&p.camera_model).ok_or_else(|| {
        anyhow!(
            "camera_model '{}' is not a COLMAP camera model; use one of {}",
            p.camera_model,
            CameraModel::ALL.map(|m| m.name()).join(", ")
        )
    })?;
    Ok(SfmOptions {
        camera: CameraMode::parse(&p.camera)?,
        camera_model,
        max_image_size: p.max_image_size,
        max_num_features: p.max_num_features,
        matcher: Matcher::parse(&p.matcher)?,
        exhaustive_max_images: p.exhaustive_max_images,
        sequential_overlap: p.sequential_overlap,
        min_registered_share: p.min_registered_share,
        extra: p.colmap_options.clone(),
        threads,
    })
}

struct SfmStage;

impl Stage for SfmStage {
    const NAME: &'static str = "sfm";
    const ABOUT: &'static str = "Structure from motion with COLMAP: a folder of photos (JPEG, PNG, TIFF, sub-folders included) → a COLMAP dataset (images/, sparse/0/) with its summary sfm.json";
    const INPUTS: &'static [InputDecl] = &[InputDecl {
        name: "images",
        help: "Folder of photos (the pipeline's dataset.path with dataset.kind images)",
        required: true,
    }];
    const OUTPUT_KIND: &'static str = KIND;
    const OUTPUT_SCHEMA: u32 = SCHEMA_VERSION;
    const OUTPUTS: &'static [&'static str] = &[
        SUMMARY_FILE,
        TIMINGS_FILE,
        "sparse/0/cameras.bin",
        "sparse/0/images.bin",
        "sparse/0/points3D.bin",
    ];
    type Params = SfmParams;

    fn validate(p: &SfmParams) -> anyhow::Result<()> {
        sfm::check_options(&options(p, 1)?)?;
        Ok(())
    }

    fn tools() -> BTreeMap<String, String> {
        BTreeMap::from([("colmap".to_owned(), Colmap::identity())])
    }

    fn run(ctx: &mut StageContext, p: &SfmParams) -> anyhow::Result<()> {
        let photos = ctx.input("images")?.to_owned();
        let opts = options(p, ctx.threads())?;
        let outcome = run_sfm(&photos, ctx.out_dir(), ctx.work_dir(), &opts, &ctx.events)
            .with_context(|| format!("structure from motion on {}", photos.display()))?;
        let s = &outcome.summary;
        let t = &outcome.timings;
        ctx.events.info(format!(
            "{MODEL_DIR}: {} of {} photos registered, {} points, mean reprojection error {:.3} px, mean track length {:.2} ({} s features, {} s matching, {} s mapping)",
            s.images_registered,
            s.images_given,
            s.points,
            s.mean_reprojection_error_px,
            s.mean_track_length,
            t.feature_extraction_s.round(),
            t.matching_s.round(),
            t.mapping_s.round()
        ));
        ctx.write_timings(&serde_json::to_value(t)?)?;
        Ok(())
    }
}

fn main() -> ExitCode {
    stage_main::<SfmStage>()
}
