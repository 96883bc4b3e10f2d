//! `urbangs-report`: the run's artifacts (and its run record) → one
//! self-contained `report.html` with its `assets/`:
//!
//! ```text
//! OUT/report.html
//! OUT/assets/views/<stem>_{gt,render,error,depth,normal,dnormal}.png
//! OUT/assets/mesh/preview_<i>.png   OUT/assets/mesh.glb, mesh.ply
//! OUT/assets/mesh/viewer-data.js    the simplified mesh of the page's viewer
//! OUT/assets/partition.png          OUT/assets/sagp_histogram.svg
//! OUT/assets/splats/model.js, viewer.js  the splat viewer (stages/src/view.rs)
//! ```
//!
//! Every score on the page is read from `metrics.json`, never recomputed;
//! the per-view pictures are rendered here from the model the metrics
//! scored (the CPU rasteriser, the metrics' background), and a render
//! whose PSNR disagrees with `metrics.json` is flagged in the notes.
//! The run record comes from the runner (the spec's `run_record`) or
//! `--run-record`; wall times of cached jobs are looked up in the run
//! that executed them. Only `metrics` is required: whatever else is not
//! wired is left out, with a note saying so.

use std::process::ExitCode;

use anyhow::Context;
use urbangs_stages::report::html::{HTML_FILE, KIND, SCHEMA_VERSION, render_html};
use urbangs_stages::report::sections::{self, ReportParams};
use urbangs_stages::{InputDecl, Stage, StageContext, stage_main};

struct ReportStage;

impl Stage for ReportStage {
    const NAME: &'static str = "report";
    const ABOUT: &'static str = "Write report.html (summary, per-view pictures, metrics, training curves, SAGP, partition, mesh previews) with its assets";
    const INPUTS: &'static [InputDecl] = &[
        InputDecl {
            name: "metrics",
            help: "Metrics artifact (metrics.json): every score on the page",
            required: true,
        },
        InputDecl {
            name: "scene",
            help: "Scene artifact (test views: ground truth and cameras)",
            required: false,
        },
        InputDecl {
            name: "model",
            help: "The model the metrics scored (rendered for the per-view pictures)",
            required: false,
        },
        InputDecl {
            name: "coarse",
            help: "Coarse model artifact (its count and train_stats.json curves)",
            required: false,
        },
        InputDecl {
            name: "sagp",
            help: "SAGP model artifact (before/after counts, score histogram)",
            required: false,
        },
        InputDecl {
            name: "blocks",
            help: "Refined block models (counts and curves per block)",
            required: false,
        },
        InputDecl {
            name: "plan",
            help: "Partition artifact (its picture and block table)",
            required: false,
        },
        InputDecl {
            name: "mesh",
            help: "Mesh artifact (previews; mesh.glb and mesh.ply are linked)",
            required: false,
        },
        InputDecl {
            name: "sfm",
            help: "Structure-from-motion artifact (its sfm.json summary)",
            required: false,
        },
    ];
    const OUTPUT_KIND: &'static str = KIND;
    const OUTPUT_SCHEMA: u32 = SCHEMA_VERSION;
    const OUTPUTS: &'static [&'static str] = &[HTML_FILE];
    type Params = ReportParams;

    fn run(ctx: &mut StageContext, p: &ReportParams) -> anyhow::Result<()> {
        let r = sections::gather(ctx, p)?;
        let path = ctx.out_dir().join(HTML_FILE);
        std::fs::write(&path, render_html(&r))
            .with_context(|| format!("writing {}", path.display()))?;
        // The page is the run's page: it carries the run id, the command and
        // the wall times, so it is volatile; its pictures are the content.
        ctx.mark_volatile(HTML_FILE);
        ctx.events.info(format!("report: {}", path.display()));
        Ok(())
    }
}

fn main() -> ExitCode {
    stage_main::<ReportStage>()
}
