//! `urbangs-sagp`: global pruning of the coarse model before partitioning
//! (paper §3.3), so that redundant Gaussians do not pull views into blocks.
//! Renders the training views to gather hit counts and `Σ α·T`
//! (`engine::sagp::visibility`), scores with SAGP or an ablation baseline
//! (`engine::sagp::score`), prunes by fraction or threshold, and writes the
//! pruned model with `sagp_report.json` and a score histogram (`.svg`).

use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use serde_json::json;
use urbangs_artifacts::model::{KIND, SCHEMA_VERSION, read_model, require_gaussians, write_model};
use urbangs_artifacts::scene::{Scene, Split};
use urbangs_engine::camera::Camera;
use urbangs_engine::raster::{CpuRasterizer, RenderOptions};
use urbangs_engine::sagp::{self, MethodParams, PruneMethod, PruneRule, SagpParams, keep_mask};
use urbangs_stages::{InputDecl, Stage, StageContext, stage_main};

const REPORT_FILE: &str = "sagp_report.json";
const HISTOGRAM_FILE: &str = "sagp_histogram.svg";
const HISTOGRAM_BINS: usize = 40;

#[derive(clap::Args, Serialize, Deserialize, Clone, Debug)]
struct Params {
    /// Importance score: sagp, lightgaussian, lwp or opacity
    #[arg(long, default_value_t = PruneMethod::Sagp)]
    method: PruneMethod,
    /// fraction (prune the lowest-scoring `fraction`, how the ablation
    /// compares methods at equal count) or threshold (prune S ≤ threshold)
    #[arg(long, default_value = "fraction")]
    rule: String,
    /// Share of the Gaussians the fraction rule prunes, in [0, 1]
    #[arg(long, default_value_t = 0.6)]
    fraction: f64,
    /// Score at or below which the threshold rule prunes
    #[arg(long, default_value_t = 0.05)]
    threshold: f32,
    #[command(flatten)]
    #[serde(flatten)]
    sagp: SagpParams,
}

impl Params {
    fn rule(&self) -> anyhow::Result<PruneRule> {
        match self.rule.as_str() {
            "fraction" => {
                if !(0.0..=1.0).contains(&self.fraction) {
                    bail!("fraction must be in [0, 1], got {}", self.fraction);
                }
                Ok(PruneRule::Fraction(self.fraction))
            }
            "threshold" => {
                if !self.threshold.is_finite() {
                    bail!("threshold must be a finite number, got {}", self.threshold);
                }
                Ok(PruneRule::Threshold(self.threshold))
            }
            other => bail!("rule must be 'fraction' or 'threshold', got '{other}'"),
        }
    }

    fn method_params(&self) -> anyhow::Result<MethodParams> {
        Ok(MethodParams {
            sagp: self.sagp.checked().map_err(anyhow::Error::msg)?,
            ..MethodParams::default()
        })
    }
}

/// A bar chart of the histogram with the pruning cut marked.
fn histogram_svg(counts: &[u64], lo: f32, hi: f32, cut: Option<f32>, title: &str) -> String {
    let (w, h, pad) = (640.0f64, 320.0f64, 40.0f64);
    let max = counts.iter().copied().max().unwrap_or(0).max(1) as f64;
    let bw = (w - 2.0 * pad) / counts.len().max(1) as f64;
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"12\">\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
         <text x=\"{pad}\" y=\"20\">{title}</text>\n"
    );
    for (i, &c) in counts.iter().enumerate() {
        // Square-root heights: the unseen Gaussians' spike at 0 would
        // otherwise flatten every other bar.
        let bh = (c as f64 / max).sqrt() * (h - 2.0 * pad);
        s += &format!(
            "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{bh:.1}\" fill=\"#4477aa\"><title>{c}</title></rect>\n",
            pad + i as f64 * bw,
            h - pad - bh,
            (bw - 1.0).max(0.5)
        );
    }
    if let Some(c) = cut.filter(|_| hi > lo) {
        let x = pad + ((c - lo) / (hi - lo)).clamp(0.0, 1.0) as f64 * (w - 2.0 * pad);
        s += &format!(
            "<line x1=\"{x:.1}\" y1=\"{pad}\" x2=\"{x:.1}\" y2=\"{:.1}\" stroke=\"#cc3311\" stroke-width=\"2\"/>\n",
            h - pad
        );
    }
    s += &format!(
        "<text x=\"{pad}\" y=\"{:.1}\">{lo:.3}</text>\n<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{hi:.3}</text>\n\
         <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">score (bar height: √count)</text>\n</svg>\n",
        h - pad + 16.0,
        w - pad,
        h - pad + 16.0,
        w / 2.0,
        h - 8.0
    );
    s
}

struct Sagp;

impl Stage for Sagp {
    const NAME: &'static str = "sagp";
    const ABOUT: &'static str = "Prune the coarse model with Spatially Adaptive Gaussian Pruning (or a baseline score) from the training views' visibility, writing the pruned model and a report";
    const INPUTS: &'static [InputDecl] = &[
        InputDecl {
            name: "scene",
            help: "the scene artifact (its training views are rendered for the visibility statistics)",
            required: true,
        },
        InputDecl {
            name: "model",
            help: "the model artifact to prune (the coarse model)",
            required: true,
        },
    ];
    const OUTPUT_KIND: &'static str = KIND;
    const OUTPUT_SCHEMA: u32 = SCHEMA_VERSION;
    const OUTPUTS: &'static [&'static str] = &[REPORT_FILE];
    type Params = Params;

    fn run(ctx: &mut StageContext, p: &Params) -> anyhow::Result<()> {
        let rule = p.rule()?;
        let params = p.method_params()?;
        let started = Instant::now();
        let scene_dir = ctx.input("scene")?.to_owned();
        let model_dir = ctx.input("model")?.to_owned();
        let scene = Scene::read(&scene_dir)
            .with_context(|| format!("reading the scene artifact {}", scene_dir.display()))?;
        let (model, info) = read_model(&model_dir)
            .with_context(|| format!("reading the model artifact {}", model_dir.display()))?;
        require_gaussians(&model, &model_dir)?;
        let train = scene.split_indices(Split::Train);
        if train.is_empty() {
            bail!(
                "the scene {} has no training views to gather visibility from",
                scene_dir.display()
            );
        }
        let cameras: Vec<&Camera> = train.iter().map(|&i| &scene.views()[i].camera).collect();
        ctx.events.info(format!(
            "scoring {} Gaussians with {} over {} training views",
            model.len(),
            p.method,
            cameras.len()
        ));
        let events = &ctx.events;
        let vis = sagp::visibility::accumulate(
            &CpuRasterizer,
            &model,
            &cameras,
            &RenderOptions::default(),
            |done, total| {
                events.progress(done as u64, total as u64, "rendering training views", &[])
            },
        )
        .map_err(|e| {
            anyhow::anyhow!(
                "rendering training view '{}' failed: {}",
                scene.views()[train[e.index]].name,
                e.source
            )
        })?;
        let scored = sagp::score_model(p.method, &model, &vis, &params)
            .with_context(|| format!("scoring the model {}", model_dir.display()))?;
        let keep = keep_mask(&scored.scores, &model.means, rule);
        let kept: Vec<usize> = (0..model.len()).filter(|&i| keep[i]).collect();
        let pruned_model = model.select(&kept);

        let finite = scored.scores.iter().copied().filter(|s| s.is_finite());
        let (lo, hi) = finite.fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), s| {
            (a.min(s), b.max(s))
        });
        let (lo, hi) = if lo <= hi { (lo, hi) } else { (0.0, 1.0) };
        let counts = sagp::histogram(&scored.scores, HISTOGRAM_BINS, lo, hi);
        // The effective cut: the highest pruned score.
        let cut = (0..model.len())
            .filter(|&i| !keep[i] && scored.scores[i].is_finite())
            .map(|i| scored.scores[i])
            .reduce(f32::max);
        let unseen = vis.hits.iter().filter(|&&h| h == 0).count();
        let unseen_pruned = (0..model.len())
            .filter(|&i| vis.hits[i] == 0 && !keep[i])
            .count();
        let before = model.len();
        let after = pruned_model.len();
        let pruned_fraction = if before > 0 {
            (before - after) as f64 / before as f64
        } else {
            0.0
        };
        let wall = started.elapsed().as_secs_f64();
        let report = json!({
            "method": p.method,
            "rule": rule,
            "params": p,
            "gaussians_before": before,
            "gaussians_after": after,
            "pruned": before - after,
            "pruned_fraction": pruned_fraction,
            "effective_cut": cut,
            "train_views": cameras.len(),
            "unseen_gaussians": unseen,
            "unseen_pruned": unseen_pruned,
            "grid": scored.grid,
            "histogram": { "lo": lo, "hi": hi, "bins": HISTOGRAM_BINS, "counts": counts },
        });
        ctx.write_timings(&json!({ "wall_time_s": wall }))?;
        let path = ctx.out_dir().join(REPORT_FILE);
        std::fs::write(&path, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("writing {}", path.display()))?;
        let svg = histogram_svg(
            &counts,
            lo,
            hi,
            cut,
            &format!("{} scores, {before} → {after} Gaussians", p.method),
        );
        let path = ctx.out_dir().join(HISTOGRAM_FILE);
        std::fs::write(&path, svg).with_context(|| format!("writing {}", path.display()))?;
        write_model(
            ctx.out_dir(),
            &pruned_model,
            json!({
                "pruned_by": p.method,
                "rule": rule,
                "gaussians_before": before,
                "source": info.info,
            }),
        )?;
        ctx.events.info(format!(
            "pruned {} of {before} Gaussians ({:.1}%; {unseen} never hit, {unseen_pruned} of them pruned), {after} left, {wall:.1} s",
            before - after,
            100.0 * pruned_fraction
        ));
        Ok(())
    }
}

fn main() -> ExitCode {
    stage_main::<Sagp>()
}
