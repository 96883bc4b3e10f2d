//! `urbangs view MODEL [--scene SCENE] [--plan PLAN] [--mesh MESH]
//! [--out DIR] [--serve PORT]`: the report's splat viewer for any model
//! (a model artifact, `gaussians.safetensors` or an INRIA `.ply`), written
//! as `index.html` + `assets/` into a new folder whose path it prints, or
//! served on `http://127.0.0.1:PORT/`. Not a pipeline stage: it writes no
//! artifact.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use urbangs_artifacts::manifest::Manifest;
use urbangs_artifacts::model::load_any;
use urbangs_artifacts::partition_plan::Plan;
use urbangs_artifacts::scene::Scene;
use urbangs_stages::view::{
    self, DEFAULT_MAX_MB, DEFAULT_SH_DEGREE, ViewerOptions, page_dir, write_mesh_data, write_page,
    write_viewer,
};

#[derive(Parser)]
#[command(
    name = "urbangs view",
    about = "Open a model in the splat viewer (a page that works from disk, or served on localhost)"
)]
struct Args {
    /// Model artifact directory, gaussians.safetensors or INRIA .ply
    model: PathBuf,
    /// Scene artifact: its cameras become clickable frusta with their exact views
    #[arg(long)]
    scene: Option<PathBuf>,
    /// Partition artifact: colour Gaussians by owner block
    #[arg(long)]
    plan: Option<PathBuf>,
    /// Mesh artifact: offer the mesh next to the splats
    #[arg(long)]
    mesh: Option<PathBuf>,
    /// Folder for the page (new or empty); default: a new temporary folder
    #[arg(long)]
    out: Option<PathBuf>,
    /// Serve the page on 127.0.0.1:PORT (0: any free port) until interrupted
    #[arg(long, value_name = "PORT")]
    serve: Option<u16>,
    /// Size limit of the model data in MB; above it the most opaque Gaussians are shown
    #[arg(long, default_value_t = DEFAULT_MAX_MB)]
    max_mb: f64,
    /// Highest SH degree to show (lower: a smaller page)
    #[arg(long, default_value_t = DEFAULT_SH_DEGREE)]
    sh_degree: u32,
    /// Background colour r,g,b in [0, 1] (as `urbangs render --background`)
    #[arg(long, value_parser = urbangs_engine::config::parse_rgb, default_value = "0,0,0")]
    background: [f32; 3],
}

fn run(a: &Args) -> anyhow::Result<()> {
    let g =
        load_any(&a.model).with_context(|| format!("loading the model {}", a.model.display()))?;
    let scene = match &a.scene {
        Some(d) => {
            Some(Scene::read(d).with_context(|| format!("reading the scene {}", d.display()))?)
        }
        None => None,
    };
    let plan = match &a.plan {
        Some(d) => {
            Some(Plan::read(d).with_context(|| format!("reading the partition {}", d.display()))?)
        }
        None => None,
    };
    let opts = ViewerOptions {
        max_mb: a.max_mb,
        sh_degree: a.sh_degree,
        background: a.background,
    };
    let dir = page_dir(a.out.as_deref())?;
    let up = scene.as_ref().map_or([0.0, 0.0, 1.0], |s| s.info.up);
    let mesh_data = match &a.mesh {
        Some(m) => Some(write_mesh_data(&dir, m, up)?),
        None => None,
    };
    let section = write_viewer(&dir, &g, scene.as_ref(), plan.as_ref(), mesh_data, &opts)?;
    // A model artifact's folder is named by its cache key: name its stage.
    let name = match Manifest::read(&a.model) {
        Ok(m) => format!("{} model", m.producer.stage),
        Err(_) => a.model.file_name().map_or_else(
            || a.model.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        ),
    };
    let title = format!("UrbanGS viewer: {name}");
    let page = write_page(&dir, &title, &section)?;
    if let Some(note) = &section.limit_note {
        eprintln!("note: {note} (--max-mb)");
    }
    match a.serve {
        None => println!("{}", page.display()),
        Some(port) => view::serve(&dir, port, |addr| {
            println!(
                "serving {} on http://{addr}/{} (Ctrl-C stops)",
                dir.display(),
                view::PAGE_FILE
            );
        })?,
    }
    Ok(())
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("urbangs view: {e:#}");
            ExitCode::FAILURE
        }
    }
}
