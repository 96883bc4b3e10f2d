//! `urbangs-mesh`: model + scene → `mesh` artifact. Renders depth (the
//! intersection depth `D̂` or the median depth) and colour at the training
//! views, fuses them into a sparse TSDF (`urbangs_engine::mesh::tsdf`),
//! extracts the zero level with marching cubes and keeps the largest
//! connected components. Writes `mesh.ply`, `mesh.glb` and `mesh.json`
//! (counts, voxel memory, and under `fusion` the extraction and the views
//! fused, which the metrics stage reruns on exact depth for its oracle row).

use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use urbangs_artifacts::mesh::{self, FusionRecord, write_mesh_files};
use urbangs_artifacts::model::load_renderable;
use urbangs_artifacts::protocol::Event;
use urbangs_artifacts::scene::{Scene, Split};
use urbangs_engine::mesh::fusion::{
    DepthSource, Extraction, default_params_for, render_fusion_frame,
};
use urbangs_engine::mesh::postprocess::CleanupOptions;
use urbangs_engine::raster::CpuRasterizer;
use urbangs_stages::{InputDecl, Stage, StageContext, stage_main};

#[derive(clap::Args, Serialize, Deserialize, Clone, Debug)]
struct MeshParams {
    /// Depth to fuse: intersection (UrbanGS D̂) or median
    #[arg(long, default_value_t = DepthSource::Intersection)]
    depth: DepthSource,
    /// Voxel edge length (default: max(depth_trunc / 1024, scene radius / median fx))
    #[arg(long)]
    voxel_length: Option<f64>,
    /// SDF truncation distance (default: 5 × voxel_length)
    #[arg(long)]
    sdf_trunc: Option<f64>,
    /// Depths beyond this are ignored (default: 2 × scene camera radius)
    #[arg(long)]
    depth_trunc: Option<f64>,
    /// Pixels whose accumulated opacity is below this are not fused
    #[arg(long, default_value_t = 0.5)]
    alpha_min: f32,
    /// Connected components kept (largest first)
    #[arg(long, default_value_t = CleanupOptions::default().keep_components)]
    keep_components: usize,
    /// Components with fewer triangles are dropped
    #[arg(long, default_value_t = CleanupOptions::default().min_component_triangles)]
    min_component_triangles: usize,
    /// Fuse at most this many training views, evenly spaced (default: all)
    #[arg(long)]
    max_views: Option<usize>,
}

struct MeshStage;

impl Stage for MeshStage {
    const NAME: &'static str = "mesh";
    const ABOUT: &'static str = "Extract a mesh: TSDF fusion of rendered depth at the training views, marching cubes, clean-up";
    const INPUTS: &'static [InputDecl] = &[
        InputDecl {
            name: "model",
            help: "model artifact directory, gaussians.safetensors or INRIA .ply",
            required: true,
        },
        InputDecl {
            name: "scene",
            help: "scene artifact directory (training cameras, scene radius)",
            required: true,
        },
    ];
    const OUTPUT_KIND: &'static str = mesh::KIND;
    const OUTPUT_SCHEMA: u32 = mesh::SCHEMA_VERSION;
    type Params = MeshParams;

    fn run(ctx: &mut StageContext, params: &MeshParams) -> anyhow::Result<()> {
        let start = Instant::now();
        if !(0.0..=1.0).contains(&params.alpha_min) {
            bail!("--alpha-min {} must lie in [0, 1]", params.alpha_min);
        }
        if params.max_views == Some(0) {
            bail!("--max-views 0 leaves nothing to fuse; omit it to use every training view");
        }
        let model_path = ctx.input("model")?.to_path_buf();
        let scene_path = ctx.input("scene")?.to_path_buf();
        let gaussians = load_renderable(&model_path)
            .with_context(|| format!("loading the model {}", model_path.display()))?;
        let scene = Scene::read(&scene_path)?;
        let views = subsample(scene.split_indices(Split::Train), params.max_views);
        if views.is_empty() {
            bail!(
                "the scene {} has no training views to fuse",
                scene_path.display()
            );
        }

        let radius = scene.info.bounds.camera_radius;
        let mut tsdf = default_params_for(radius, views.iter().map(|&v| &scene.views()[v].camera));
        if let Some(d) = params.depth_trunc {
            tsdf.depth_trunc = d;
        }
        if let Some(v) = params.voxel_length {
            tsdf.voxel_length = v;
            tsdf.sdf_trunc = 5.0 * v;
        }
        if let Some(s) = params.sdf_trunc {
            tsdf.sdf_trunc = s;
        }
        let extraction = Extraction {
            tsdf,
            cleanup: CleanupOptions {
                keep_components: params.keep_components,
                min_component_triangles: params.min_component_triangles,
            },
        };
        let mut volume = extraction.volume().with_context(|| {
            format!("scene radius {radius}; set --voxel-length/--sdf-trunc/--depth-trunc")
        })?;

        let pool = ctx.thread_pool()?;
        let mut valid_pixels = 0usize;
        let fuse_start = Instant::now();
        for (done, &v) in views.iter().enumerate() {
            let view = &scene.views()[v];
            pool.install(|| -> anyhow::Result<()> {
                let frame = render_fusion_frame(
                    &CpuRasterizer,
                    &gaussians,
                    &view.camera,
                    params.depth,
                    params.alpha_min,
                )
                .with_context(|| format!("rendering view '{}'", view.name))?;
                valid_pixels += frame.valid;
                volume
                    .integrate(&view.camera, &frame.depth, Some(&frame.color))
                    .with_context(|| format!("fusing view '{}'", view.name))?;
                Ok(())
            })?;
            ctx.events.emit(&Event::Progress {
                done: done as u64 + 1,
                total: views.len() as u64,
                msg: view.name.clone(),
                metrics: [("blocks".to_owned(), volume.block_count() as f64)]
                    .into_iter()
                    .collect(),
            });
        }
        let fuse_s = fuse_start.elapsed().as_secs_f64();

        let extract_start = Instant::now();
        let extracted = pool.install(|| extraction.extract(&volume));
        let extract_s = extract_start.elapsed().as_secs_f64();
        let report = extracted.cleanup;
        if extracted.mesh.triangles.is_empty() {
            bail!(
                "the fused surface is empty after clean-up ({} raw triangles, {} of {} components under {} triangles); \
                 check --alpha-min ({}), --depth-trunc ({}) and --voxel-length ({})",
                extracted.raw_triangles,
                report.components - report.kept_components,
                report.components,
                params.min_component_triangles,
                params.alpha_min,
                tsdf.depth_trunc,
                tsdf.voxel_length,
            );
        }
        let stats = serde_json::json!({
            "depth": params.depth,
            "tsdf": tsdf,
            "alpha_min": params.alpha_min,
            "views_used": views.len(),
            "valid_pixels": valid_pixels,
            "blocks": volume.block_count(),
            "voxel_bytes": volume.voxel_bytes(),
            "raw_triangles": extracted.raw_triangles,
            "cleanup": report,
        });
        ctx.write_timings(&serde_json::json!({
            "fuse_seconds": fuse_s,
            "extract_seconds": extract_s,
            "total_seconds": start.elapsed().as_secs_f64(),
        }))?;
        let fusion = FusionRecord {
            extraction,
            views: views
                .iter()
                .map(|&v| scene.views()[v].name.clone())
                .collect(),
        };
        write_mesh_files(ctx.out_dir(), &extracted.mesh, &fusion, stats)?;
        Ok(())
    }
}

/// At most `max` of `views`, evenly spaced and in order.
fn subsample(views: Vec<usize>, max: Option<usize>) -> Vec<usize> {
    match max {
        Some(m) if m < views.len() => (0..m).map(|i| views[i * views.len() / m]).collect(),
        _ => views,
    }
}

fn main() -> ExitCode {
    stage_main::<MeshStage>()
}
