//! `urbangs-render`: renders a model from a scene's cameras.
//!
//! ```text
//! OUT/rgb/<stem>.png                      colour (8-bit sRGB-less, as trained)
//! OUT/depth/<stem>.npy  depth/<stem>.png  intersection depth D̂ (H×W f32, 0 = empty) + turbo preview
//! OUT/normal/<stem>.npy normal/<stem>.png camera-frame normals (H×W×3 f32) + (n+1)/2 preview
//! OUT/alpha/<stem>.png                    accumulated opacity
//! ```
//! `--views` takes `test`, `train`, `all` or a comma-separated list of
//! image names (as in the COLMAP model) or their stems.

use std::process::ExitCode;

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use urbangs_artifacts::model::load_renderable;
use urbangs_artifacts::npy;
use urbangs_artifacts::protocol::Event;
use urbangs_artifacts::scene::Scene;
use urbangs_engine::raster::{CpuRasterizer, Rasterizer, RenderOptions};
use urbangs_engine::viz::{depth_preview, normal_preview};
use urbangs_stages::images::{save_png, select_views};
use urbangs_stages::{InputDecl, Stage, StageContext, stage_main};

#[derive(clap::Args, Serialize, Deserialize, Clone, Debug)]
struct RenderParams {
    /// Views to render: test, train, all, or comma-separated image names/stems
    #[arg(long, default_value = "test")]
    views: String,
    /// Outputs to write: any of rgb, depth, normal, alpha (comma-separated)
    #[arg(long, default_value = "rgb,depth,normal,alpha")]
    outputs: String,
    /// Background colour as r,g,b in [0, 1]
    #[arg(long, value_parser = urbangs_engine::config::parse_rgb, default_value = "0,0,0")]
    #[serde(with = "urbangs_engine::config::rgb_string")]
    background: [f32; 3],
}

struct RenderStage;

const OUTPUTS: [&str; 4] = ["rgb", "depth", "normal", "alpha"];

impl Stage for RenderStage {
    const NAME: &'static str = "render";
    const ABOUT: &'static str =
        "Render a model from a scene's cameras (RGB, depth, normals, alpha)";
    const INPUTS: &'static [InputDecl] = &[
        InputDecl {
            name: "model",
            help: "model artifact directory, gaussians.safetensors or INRIA .ply",
            required: true,
        },
        InputDecl {
            name: "scene",
            help: "scene artifact directory (cameras and view names)",
            required: true,
        },
    ];
    const OUTPUT_KIND: &'static str = "renders";
    const OUTPUT_SCHEMA: u32 = 1;
    type Params = RenderParams;

    fn run(ctx: &mut StageContext, params: &RenderParams) -> anyhow::Result<()> {
        let outputs: Vec<&str> = params.outputs.split(',').map(str::trim).collect();
        if let Some(bad) = outputs.iter().find(|o| !OUTPUTS.contains(o)) {
            bail!(
                "--outputs: unknown output '{bad}'; choose from {}",
                OUTPUTS.join(", ")
            );
        }
        let background = params.background;
        let model_path = ctx.input("model")?.to_path_buf();
        let scene_path = ctx.input("scene")?.to_path_buf();
        let gaussians = load_renderable(&model_path)
            .with_context(|| format!("loading the model {}", model_path.display()))?;
        let scene = Scene::read(&scene_path)?;
        let views = select_views(&scene, &params.views)?;
        let out = ctx.out_dir().to_path_buf();
        for o in &outputs {
            std::fs::create_dir_all(out.join(o))?;
        }
        let opts = RenderOptions {
            background,
            ..Default::default()
        };
        let pool = ctx.thread_pool()?;
        for (done, &v) in views.iter().enumerate() {
            let view = &scene.views()[v];
            let (r, _) = pool
                .install(|| CpuRasterizer.forward(&gaussians, &view.camera, &opts))
                .with_context(|| format!("rendering view '{}'", view.name))?;
            let stem = view.stem();
            for o in &outputs {
                let dir = out.join(o);
                match *o {
                    "rgb" => save_png(&r.rgb, &dir.join(format!("{stem}.png")))?,
                    "alpha" => save_png(&r.alpha, &dir.join(format!("{stem}.png")))?,
                    "depth" => {
                        let (w, h) = (r.depth.width, r.depth.height);
                        npy::write_f32(&dir.join(format!("{stem}.npy")), &[h, w], &r.depth.data)?;
                        save_png(&depth_preview(&r.depth), &dir.join(format!("{stem}.png")))?;
                    }
                    _ => {
                        let (w, h) = (r.normal.width, r.normal.height);
                        npy::write_f32(
                            &dir.join(format!("{stem}.npy")),
                            &[h, w, 3],
                            &r.normal.data,
                        )?;
                        save_png(&normal_preview(&r.normal), &dir.join(format!("{stem}.png")))?;
                    }
                }
            }
            ctx.events.emit(&Event::Progress {
                done: done as u64 + 1,
                total: views.len() as u64,
                msg: view.name.clone(),
                metrics: Default::default(),
            });
        }
        Ok(())
    }
}

fn main() -> ExitCode {
    stage_main::<RenderStage>()
}
