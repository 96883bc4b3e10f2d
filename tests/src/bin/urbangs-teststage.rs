//! `urbangs-teststage`: a stage for the runner's tests, built on the real
//! harness. It writes `out.txt` (its `value`, fan-out item and the contents
//! of its inputs, so content flows downstream), and on request sleeps with
//! progress events, fails, fails until its work directory has seen N
//! attempts (intra-stage resume), waits for a file, exits 0 without its
//! declared output, publishes a fan-out list `blocks`, or writes a given
//! `metrics.json`.

use std::path::Path;
use std::process::ExitCode;

use anyhow::bail;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use urbangs_artifacts::manifest::{ArtifactWriter, Producer};
use urbangs_stages::{InputDecl, Stage, StageContext, stage_main};

#[derive(clap::Args, Serialize, Deserialize, Clone, Debug)]
struct Params {
    /// Text written to out.txt.
    #[arg(long, default_value = "x")]
    value: String,
    /// Sleep this many milliseconds, in 20 progress steps.
    #[arg(long, default_value_t = 0)]
    sleep_ms: u64,
    /// Fail if this file exists (`{item}` becomes the fan-out index).
    #[arg(long)]
    fail_if: Option<String>,
    /// Fail until this is at least the N-th attempt in the work directory.
    #[arg(long, default_value_t = 0)]
    fail_attempts: u64,
    /// Exit 0 with a manifest but without out.txt, like a buggy stage.
    #[arg(long, default_value_t = false)]
    skip_output: bool,
    /// Publish `lists.blocks` with this many items.
    #[arg(long)]
    blocks: Option<u64>,
    /// Create this file, holding the stage's pid, as soon as it starts
    /// (`{item}` as above).
    #[arg(long)]
    started: Option<String>,
    /// Before finishing, wait (up to a minute) until this file exists.
    #[arg(long)]
    wait_for: Option<String>,
    /// Also write this text as metrics.json (stands in for the metrics
    /// stage in the batch tests).
    #[arg(long)]
    metrics_json: Option<String>,
}

struct TestStage;

const KIND: &str = "test";

fn with_item(path: &str, ctx: &StageContext) -> String {
    let item = ctx
        .item()
        .map(|i| i.index.to_string())
        .unwrap_or_else(|| "none".into());
    path.replace("{item}", &item)
}

/// What an input contributes to out.txt: an artifact's out.txt, or every
/// file of a plain directory (an external dataset).
fn describe_input(dir: &Path) -> anyhow::Result<String> {
    let out = dir.join("out.txt");
    if out.exists() {
        return Ok(std::fs::read_to_string(out)?.trim().replace('\n', "; "));
    }
    let mut names: Vec<_> = std::fs::read_dir(dir)?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_file())
        .collect();
    names.sort();
    let mut s = String::new();
    for n in names {
        let text = std::fs::read_to_string(&n)?;
        s.push_str(&format!(
            "{}={} ",
            n.file_name().unwrap_or_default().to_string_lossy(),
            text.trim()
        ));
    }
    Ok(s.trim().to_owned())
}

impl Stage for TestStage {
    const HIDDEN: bool = true;
    const NAME: &'static str = "teststage";
    const ABOUT: &'static str = "Test stage for the runner's tests";
    const INPUTS: &'static [InputDecl] = &[
        InputDecl {
            name: "in",
            help: "an upstream artifact (or a list of them)",
            required: false,
        },
        InputDecl {
            name: "in2",
            help: "a second upstream artifact",
            required: false,
        },
        InputDecl {
            name: "dataset",
            help: "a dataset directory",
            required: false,
        },
    ];
    const OUTPUT_KIND: &'static str = KIND;
    const OUTPUT_SCHEMA: u32 = 1;
    const OUTPUTS: &'static [&'static str] = &["out.txt"];
    type Params = Params;

    fn run(ctx: &mut StageContext, p: &Params) -> anyhow::Result<()> {
        if let Some(s) = &p.started {
            std::fs::write(with_item(s, ctx), std::process::id().to_string())?;
        }
        let attempts_file = ctx.work_dir().join("attempts");
        let attempt = std::fs::read_to_string(&attempts_file)
            .ok()
            .and_then(|s| s.trim().parse::<u64>().ok())
            .unwrap_or(0)
            + 1;
        std::fs::write(&attempts_file, attempt.to_string())?;
        ctx.events.info(format!(
            "attempt {attempt}, device {:?}, threads {:?}",
            ctx.device(),
            ctx.spec.threads
        ));
        for i in 0..20 {
            ctx.events
                .progress(i, 20, "sleeping", &[("loss", 1.0 / (i + 1) as f64)]);
            std::thread::sleep(std::time::Duration::from_millis(p.sleep_ms / 20));
        }
        ctx.events.progress(20, 20, "sleeping", &[]);
        if let Some(w) = &p.wait_for {
            let w = with_item(w, ctx);
            let start = std::time::Instant::now();
            while !Path::new(&w).exists() {
                if start.elapsed().as_secs() > 60 {
                    bail!("gave up waiting for {w}");
                }
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
        }
        if let Some(f) = &p.fail_if {
            let f = with_item(f, ctx);
            if Path::new(&f).exists() {
                bail!("failing on purpose: {f} exists");
            }
        }
        if attempt < p.fail_attempts {
            bail!(
                "failing on purpose: attempt {attempt} of {}",
                p.fail_attempts
            );
        }
        let mut out = format!("value={}\n", p.value);
        if let Some(item) = ctx.item() {
            out.push_str(&format!("item={} {}\n", item.index, item.value));
        }
        let names: Vec<String> = ctx.spec.inputs.keys().cloned().collect();
        for name in names {
            let dirs = ctx.input_list(&name)?;
            let parts: Vec<String> = dirs
                .iter()
                .map(|d| describe_input(d))
                .collect::<anyhow::Result<_>>()?;
            out.push_str(&format!("{name}[{}]: {}\n", dirs.len(), parts.join(" | ")));
        }
        std::fs::write(ctx.out_dir().join("attempts.txt"), attempt.to_string())?;
        if let Some(n) = p.blocks {
            ctx.lists.insert(
                "blocks".into(),
                (0..n)
                    .map(|i| serde_json::json!({"block": i}))
                    .collect::<Vec<Value>>(),
            );
        }
        if p.skip_output {
            // Imitate a stage that bypasses the harness's own check.
            ArtifactWriter::new(ctx.out_dir(), KIND, 1).finish(
                Producer {
                    stage: ctx.spec.stage.clone(),
                    executable: "urbangs-teststage".into(),
                    version: env!("CARGO_PKG_VERSION").into(),
                },
                ctx.spec.cache_key.clone(),
                ctx.spec.input_hashes.clone(),
                serde_json::to_value(p)?,
            )?;
            std::process::exit(0);
        }
        if let Some(m) = &p.metrics_json {
            std::fs::write(ctx.out_dir().join("metrics.json"), m)?;
        }
        std::fs::write(ctx.out_dir().join("out.txt"), out)?;
        Ok(())
    }
}

fn main() -> ExitCode {
    stage_main::<TestStage>()
}
