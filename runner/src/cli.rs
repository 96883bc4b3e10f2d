//! The command line: runner subcommands (`run`, `batch`, `status`, `dag`,
//! `gc`, `report`) and git-style dispatch of anything else to
//! `urbangs-<stage>`. `urbangs report` with the stage harness's own flags
//! (`--out`, `--spec`, `--describe`) runs `urbangs-report` by hand like any
//! other stage.
//!
//! Exit codes: 0 success; 1 a stage failed; 2 bad command line or
//! pipeline (YAML, references, cycles, params); 3 the workspace is locked
//! by another run; 130 interrupted.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

use clap::{Args, Parser, Subcommand};

use crate::dag::{self, Format};
use crate::executor::{Capacity, Executor, LocalExecutor, SlurmExecutor};
use crate::gc;
use crate::jobs::Model;
use crate::pipeline::{Override, Pipeline};
use crate::progress::Progress;
use crate::record::{RunRecord, RunStatus};
use crate::reference;
use crate::run::{self, RunOptions};
use crate::signals;
use crate::stageinfo::{self, StageInfos};
use crate::status;
use crate::workspace::{self, Workspace, WorkspaceLock};

const SUBCOMMANDS: &[&str] = &[
    "run", "batch", "status", "dag", "gc", "report", "stages", "help",
];
/// Flags that only a stage executable takes: `urbangs report --out DIR`
/// is the report stage run by hand, not the runner's `report`.
const STAGE_FLAGS: &[&str] = &["--out", "--spec", "--describe"];

#[derive(Parser)]
#[command(
    name = "urbangs",
    version,
    about = "UrbanGS: city-scale Gaussian Splatting as a cached, resumable pipeline",
    after_help = "Any other command runs a stage by hand: `urbangs synth --preset tiny --out DIR` runs urbangs-synth."
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run the pipeline: execute stale stages, reuse cached ones.
    Run(RunArgs),
    /// Run a batch of scenes / ablation entries, then write one report.
    Batch(BatchArgs),
    /// Show every stage (and fan-out item): cached, stale, failed or missing.
    Status {
        #[command(flatten)]
        common: Common,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
    /// Draw the pipeline graph.
    Dag {
        /// Pipeline file.
        #[arg(default_value = "pipeline.yaml")]
        pipeline: PathBuf,
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        #[arg(long, value_enum, default_value_t = Format::Mermaid)]
        format: Format,
    },
    /// List the installed stages, or print their parameter reference.
    Stages {
        /// The full reference as Markdown (what docs/stages.md holds).
        #[arg(long)]
        markdown: bool,
    },
    /// Remove artifacts and work directories the latest run did not use.
    Gc {
        #[arg(long, env = "URBANGS_WORKSPACE", default_value = ".urbangs")]
        workspace: PathBuf,
        /// Only list what would be removed.
        #[arg(long)]
        dry_run: bool,
    },
    /// Regenerate the report of the workspace's latest run: the same
    /// pipeline and `--set` values, only the report stage reruns (everything
    /// it shows must be cached).
    Report {
        #[arg(long, env = "URBANGS_WORKSPACE", default_value = ".urbangs")]
        workspace: PathBuf,
        /// Further overrides, e.g. `--set report.views=test`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
    },
}

#[derive(Args)]
struct Common {
    /// Pipeline file.
    #[arg(default_value = "pipeline.yaml")]
    pipeline: PathBuf,
    /// Workspace directory (artifacts, work dirs, logs, run records).
    #[arg(long, env = "URBANGS_WORKSPACE", default_value = ".urbangs")]
    workspace: PathBuf,
    /// Override a value; VALUE is YAML: `train.lambda_dn=0`,
    /// `partition.block_dim=[2,2]`, `engine.backend=wgpu`, `dataset.path=DIR`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Only run this stage and what it needs.
    #[arg(long, value_name = "STAGE")]
    until: Option<String>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum ExecutorKind {
    Local,
    Slurm,
}

#[derive(Args)]
struct RunArgs {
    #[command(flatten)]
    common: Common,
    /// Rerun this stage and everything downstream of it.
    #[arg(long, value_name = "STAGE")]
    from: Option<String>,
    /// Rerun this stage even if cached (repeatable).
    #[arg(long, value_name = "STAGE")]
    force: Vec<String>,
    /// Show what would run, run nothing.
    #[arg(long)]
    dry_run: bool,
    #[command(flatten)]
    exec: ExecArgs,
}

/// Where jobs run and how many at once (`run` and `batch`).
#[derive(Args)]
struct ExecArgs {
    /// Jobs running at once (default: number of CPUs).
    #[arg(long, short = 'j')]
    jobs: Option<usize>,
    /// GPU slots the local executor hands out (default 1).
    #[arg(long, env = "URBANGS_GPUS")]
    gpus: Option<usize>,
    #[arg(long, value_enum, default_value_t = ExecutorKind::Local)]
    executor: ExecutorKind,
}

impl ExecArgs {
    /// A fresh executor of the requested kind.
    fn executor(&self) -> anyhow::Result<Box<dyn Executor>> {
        Ok(match self.executor {
            ExecutorKind::Local => {
                Box::new(LocalExecutor::new(Capacity::detect(self.jobs, self.gpus)))
            }
            ExecutorKind::Slurm => Box::new(SlurmExecutor::new(self.jobs)?),
        })
    }
}

#[derive(Args)]
struct BatchArgs {
    /// Batch file: `entries:` each with a name, optional pipeline, dataset and `set:` overrides.
    batch: PathBuf,
    /// Workspace directory shared by every entry (so identical stages are computed once).
    #[arg(long, env = "URBANGS_WORKSPACE", default_value = ".urbangs")]
    workspace: PathBuf,
    /// Report directory (default: <workspace>/batches/<batch name>/).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Override a value in every entry, after the batch file's own overrides.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Run only this entry (repeatable); the report then lists only these.
    #[arg(long, value_name = "ENTRY")]
    only: Vec<String>,
    /// Relative dataset paths of the entries start here (default: the batch file's `data_root`, else its folder).
    #[arg(long)]
    data_root: Option<PathBuf>,
    /// Show what each entry would run, run nothing.
    #[arg(long)]
    dry_run: bool,
    /// `--jobs` counts jobs within an entry (entries run one after another).
    #[command(flatten)]
    exec: ExecArgs,
}

/// A failure with its exit code.
struct Fail(u8, anyhow::Error);

fn config<T>(r: anyhow::Result<T>) -> Result<T, Fail> {
    r.map_err(|e| Fail(2, e))
}

pub fn main() -> ExitCode {
    // `urbangs dag | head` should end quietly, not panic on a closed pipe.
    // SAFETY: setting a signal disposition before any threads exist.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let args: Vec<String> = std::env::args().collect();
    // Inside a Slurm job: run one stage and record its peak RSS.
    if args.get(1).map(String::as_str) == Some(crate::executor::SLURM_TASK_CMD) {
        return crate::executor::slurm_task_main(&args[2..]);
    }
    if let Some(first) = args.get(1)
        && !first.starts_with('-')
    {
        let by_hand = first == "report"
            && args[2..]
                .iter()
                .any(|a| STAGE_FLAGS.contains(&a.split('=').next().unwrap_or("")));
        if by_hand || !SUBCOMMANDS.contains(&first.as_str()) {
            return dispatch(first, &args[2..]);
        }
    }
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() {
                ExitCode::from(2)
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    match execute(cli, &args) {
        Ok(code) => code,
        Err(Fail(code, e)) => {
            eprintln!("error: {e:#}");
            ExitCode::from(code)
        }
    }
}

fn load(common: &Common) -> Result<Pipeline, Fail> {
    let overrides = config(
        common
            .set
            .iter()
            .map(|s| Override::parse(s))
            .collect::<anyhow::Result<Vec<_>>>(),
    )?;
    config(Pipeline::load(&common.pipeline, &overrides))
}

fn stage_flag(p: &Pipeline, flag: &str, id: &Option<String>) -> Result<Option<usize>, Fail> {
    id.as_ref()
        .map(|id| {
            p.stage_index(id)
                .map_err(|e| Fail(2, e.context(format!("--{flag}"))))
        })
        .transpose()
}

fn execute(cli: Cli, argv: &[String]) -> Result<ExitCode, Fail> {
    match cli.cmd {
        Cmd::Dag {
            pipeline,
            set,
            format,
        } => {
            let overrides = config(
                set.iter()
                    .map(|s| Override::parse(s))
                    .collect::<anyhow::Result<Vec<_>>>(),
            )?;
            let p = config(Pipeline::load(&pipeline, &overrides))?;
            print!("{}", dag::render(&p, format));
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Status { common, json } => {
            let p = load(&common)?;
            let until = stage_flag(&p, "until", &common.until)?;
            let ws = Workspace::new(&common.workspace);
            let model = config(Model::prepare(&p, &ws, &mut StageInfos::default()))?;
            let rows = status::status_rows(&model, &p.needed(until));
            if json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&rows).expect("status rows serialise")
                );
            } else {
                status::print_status(&rows);
            }
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Stages { markdown } => {
            let stages = stageinfo::all_stages();
            if stages.is_empty() {
                return Err(Fail(
                    2,
                    anyhow::anyhow!(
                        "no stage executables next to urbangs or in $URBANGS_STAGE_PATH; build them with `cargo build --release`"
                    ),
                ));
            }
            if markdown {
                print!("{}", reference::markdown(&stages));
            } else {
                print!("{}", reference::summary(&stages));
            }
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Gc { workspace, dry_run } => {
            let ws = Workspace::new(&workspace);
            let _lock = lock(&ws)?;
            let report = gc::gc(&ws, dry_run).map_err(|e| Fail(1, e))?;
            for r in &report.removed {
                println!(
                    "{} {}",
                    if dry_run { "would remove" } else { "removed" },
                    r.display()
                );
            }
            println!(
                "{} {} entries, {:.1} MiB",
                if dry_run { "would free" } else { "freed" },
                report.removed.len(),
                report.bytes as f64 / (1u64 << 20) as f64
            );
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Run(a) => run_cmd(a, argv),
        Cmd::Report { workspace, set } => report_cmd(&workspace, set),
        Cmd::Batch(a) => batch_cmd(a, argv),
    }
}

/// `urbangs report`: replays the latest run's command line with
/// `--until <report> --force <report>`, after checking that nothing but
/// the report would run. The new run record holds the equivalent `urbangs
/// run` command line, so `urbangs report` can be repeated.
fn report_cmd(workspace: &Path, extra_set: Vec<String>) -> Result<ExitCode, Fail> {
    let ws = Workspace::new(workspace);
    let Some(latest) = RunRecord::latest(&ws.runs()) else {
        return Err(Fail(
            2,
            anyhow::anyhow!(
                "no run record in {}: run `urbangs run --workspace {}` first",
                ws.runs().display(),
                workspace.display()
            ),
        ));
    };
    let replay = match Cli::try_parse_from(&latest.args) {
        Ok(Cli { cmd: Cmd::Run(a) }) => a,
        _ => {
            return Err(Fail(
                2,
                anyhow::anyhow!(
                    "the latest run record ({}) does not hold an `urbangs run` command line: {:?}",
                    latest.run_id,
                    latest.args
                ),
            ));
        }
    };
    let pipeline = if latest.pipeline.is_file() {
        latest.pipeline.clone()
    } else {
        replay.common.pipeline.clone()
    };
    if !pipeline.is_file() {
        return Err(Fail(
            2,
            anyhow::anyhow!(
                "the pipeline of run {} ({}) is not there any more (run it from the directory it ran in)",
                latest.run_id,
                latest.pipeline.display()
            ),
        ));
    }
    let pipeline = std::fs::canonicalize(&pipeline).unwrap_or(pipeline);
    let mut set = replay.common.set.clone();
    set.extend(extra_set);
    let common = Common {
        pipeline: pipeline.clone(),
        workspace: ws.root.clone(),
        set: set.clone(),
        until: None,
    };
    let p = load(&common)?;
    let Some(report) = p.stages.iter().find(|s| s.def.run == "report") else {
        return Err(Fail(
            2,
            anyhow::anyhow!("{} has no stage that runs `report`", pipeline.display()),
        ));
    };
    let id = report.id.clone();
    let ri = p.stage_index(&id).map_err(|e| Fail(2, e))?;
    let model = config(Model::prepare(&p, &ws, &mut StageInfos::default()))?;
    let stale: Vec<String> = status::status_rows(&model, &p.needed(Some(ri)))
        .into_iter()
        .filter(|r| r.stage != id && !matches!(r.state, "cached" | "skipped"))
        .map(|r| match r.item {
            Some(i) => format!("{}[{i}] ({})", r.stage, r.state),
            None => format!("{} ({})", r.stage, r.state),
        })
        .collect();
    if !stale.is_empty() {
        return Err(Fail(
            1,
            anyhow::anyhow!(
                "`urbangs report` only reruns the report, but these stages are not cached: {}; \
                 run `urbangs run {} --workspace {}` first",
                stale.join(", "),
                pipeline.display(),
                ws.root.display()
            ),
        ));
    }
    let mut argv: Vec<String> = vec![
        latest
            .args
            .first()
            .cloned()
            .unwrap_or_else(|| "urbangs".into()),
        "run".into(),
        pipeline.display().to_string(),
        "--workspace".into(),
        ws.root.display().to_string(),
    ];
    for s in &set {
        argv.push("--set".into());
        argv.push(s.clone());
    }
    argv.extend(["--until".into(), id.clone()]);
    let code = run_cmd(
        RunArgs {
            common: Common {
                until: Some(id.clone()),
                ..common
            },
            from: None,
            force: vec![id.clone()],
            dry_run: false,
            // The report runs here even when the replayed run used Slurm.
            exec: ExecArgs {
                executor: ExecutorKind::Local,
                ..replay.exec
            },
        },
        &argv,
    )?;
    if let Some(rec) = RunRecord::latest(&ws.runs())
        && let Some(dir) = rec
            .jobs
            .iter()
            .find(|j| j.stage == id)
            .and_then(|j| j.artifact.as_ref())
    {
        println!("report: {}", dir.join("report.html").display());
    }
    Ok(code)
}

fn batch_cmd(a: BatchArgs, argv: &[String]) -> Result<ExitCode, Fail> {
    use crate::batch::{self, Batch, BatchOptions};
    let b = config(Batch::load(&a.batch, a.data_root.as_deref()))?;
    let set = config(
        a.set
            .iter()
            .map(|s| Override::parse(s))
            .collect::<anyhow::Result<Vec<_>>>(),
    )?;
    let opts = BatchOptions {
        workspace: Workspace::new(&a.workspace),
        out: a.out.clone(),
        set,
        only: a.only.clone(),
        args: argv.to_vec(),
    };
    config(batch::select(&b, &opts.only))?;
    if a.dry_run {
        let bad = config(batch::dry_run(&b, &opts))?;
        if !bad.is_empty() {
            eprintln!(
                "error: {} entr{} cannot run as configured: {}",
                bad.len(),
                if bad.len() == 1 { "y" } else { "ies" },
                bad.join(", ")
            );
            return Ok(ExitCode::from(2));
        }
        return Ok(ExitCode::SUCCESS);
    }
    let mut progress = Progress::new();
    let _lock = begin(&opts.workspace, &mut progress)?;
    let mut make_exec = || a.exec.executor();
    let outcome =
        batch::run_batch(&b, &opts, &mut make_exec, &mut progress).map_err(|e| Fail(1, e))?;
    if outcome.interrupted {
        return Ok(ExitCode::from(130));
    }
    if outcome.any_failed() {
        let names: Vec<&str> = outcome
            .report
            .entries
            .iter()
            .filter(|e| e.status != batch::EntryStatus::Ok)
            .map(|e| e.name.as_str())
            .collect();
        eprintln!(
            "error: {} of {} entries failed ({}); see {}",
            names.len(),
            outcome.report.entries.len(),
            names.join(", "),
            outcome.out_dir.join(batch::REPORT_MD).display()
        );
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}

fn run_cmd(a: RunArgs, argv: &[String]) -> Result<ExitCode, Fail> {
    let p = load(&a.common)?;
    let until = stage_flag(&p, "until", &a.common.until)?;
    let from = stage_flag(&p, "from", &a.from)?;
    let mut forced = vec![false; p.stages.len()];
    if let Some(f) = from {
        for (i, d) in p.descendants(f).into_iter().enumerate() {
            forced[i] |= d;
        }
    }
    for f in &a.force {
        let i = stage_flag(&p, "force", &Some(f.clone()))?.expect("given");
        forced[i] = true;
    }
    let needed = p.needed(until);
    let ws = Workspace::new(&a.common.workspace);
    let model = config(Model::prepare(&p, &ws, &mut StageInfos::default()))?;
    if a.dry_run {
        let d = status::print_dry_run(&model, &needed, &forced);
        println!("dry run: {} job(s) or stage(s) would run", d.would_run);
        if d.errors > 0 {
            eprintln!(
                "error: {} stage(s) cannot run as configured (the 'error' rows above)",
                d.errors
            );
            return Ok(ExitCode::from(2));
        }
        return Ok(ExitCode::SUCCESS);
    }
    let mut progress = Progress::new();
    let _lock = begin(&ws, &mut progress)?;
    let opts = RunOptions {
        needed,
        forced,
        args: argv.to_vec(),
        batch: None,
    };
    let mut exec = config(a.exec.executor())?;
    let outcome = run::run(&model, &opts, exec.as_mut(), &mut progress);
    for note in exec.notes() {
        eprintln!("note: {note}");
    }
    let outcome = outcome.map_err(|e| Fail(1, e))?;
    Ok(match outcome.status {
        RunStatus::Ok => ExitCode::SUCCESS,
        RunStatus::Interrupted => ExitCode::from(130),
        RunStatus::Failed | RunStatus::Running => {
            eprintln!(
                "error: some stages failed; see {} (rerun resumes where it stopped)",
                outcome.record_path.display()
            );
            ExitCode::from(1)
        }
    })
}

/// What `run` and `batch` do before the first job: lock the workspace
/// (exit 3 when another run holds it), remove the unfinished outputs an
/// interrupted run left, and install the Ctrl-C handlers.
fn begin(ws: &Workspace, progress: &mut Progress) -> Result<WorkspaceLock, Fail> {
    let lock = lock(ws)?;
    let swept = ws.sweep_partials().map_err(|e| Fail(1, e))?;
    ws.sweep_record_temporaries().map_err(|e| Fail(1, e))?;
    if swept > 0 {
        progress.line(&format!(
            "removed {swept} unfinished output(s) left by an interrupted run"
        ));
    }
    signals::install();
    Ok(lock)
}

/// Takes the workspace lock. Exit 3 is reserved for "another run holds the
/// lock"; a workspace that cannot be one (a file, no permission) is a bad
/// argument.
fn lock(ws: &Workspace) -> Result<WorkspaceLock, Fail> {
    ws.lock().map_err(|e| {
        let code = if e.is::<workspace::Locked>() { 3 } else { 2 };
        Fail(code, e)
    })
}

/// `urbangs <stage> ARGS` → `urbangs-<stage> ARGS`.
fn dispatch(stage: &str, args: &[String]) -> ExitCode {
    let Some(exe) = stageinfo::find_executable(stage) else {
        eprintln!(
            "error: '{stage}' is not an urbangs command ({}) and no executable urbangs-{stage} was found next to urbangs or on $PATH",
            SUBCOMMANDS.join(", ")
        );
        return ExitCode::from(2);
    };
    exec_stage(&exe, args)
}

fn exec_stage(exe: &Path, args: &[String]) -> ExitCode {
    use std::os::unix::process::ExitStatusExt;
    match Command::new(exe).args(args).status() {
        Ok(s) => match (s.code(), s.signal()) {
            (Some(c), _) => ExitCode::from(c.clamp(0, 255) as u8),
            (None, Some(sig)) => ExitCode::from((128 + sig).clamp(0, 255) as u8),
            _ => ExitCode::from(1),
        },
        Err(e) => {
            eprintln!("error: cannot run {}: {e}", exe.display());
            ExitCode::from(2)
        }
    }
}
