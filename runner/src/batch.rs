//! `urbangs batch BATCH.yaml`: many runs of the pipeline (scenes, ablation
//! switches, pruning methods), one report.
//!
//! Each entry is an ordinary `urbangs run` of its pipeline file with its own
//! overrides, through [`crate::run::run`], in one workspace under one lock.
//! Artifacts are content-addressed (stage id, executable, params, input
//! hashes), so stages that two entries configure identically are computed
//! once and shared: an ablation that only changes a training weight reuses
//! the dataset, the import and the priors, and one that only changes the
//! pruning method also reuses the coarse model. Each entry leaves its own run
//! record, tagged with [`BatchTag`] (batch name, entry name, invocation id),
//! which is how records of different entries are told apart (and how `gc`
//! keeps the artifacts of every entry of the latest batch).
//!
//! The report (`<workspace>/batches/<name>/` unless `--out` says otherwise)
//! holds the paper-shaped tables — rendering (SSIM/PSNR/LPIPS), geometry
//! (P/R/F1), efficiency (#GS, model size, peak RSS, time) and per-stage costs
//! — as `report.md` and one CSV each, plus `batch.json` with everything. The
//! quality numbers are the entries' `metrics.json`; the costs come from the
//! run records: a stage an entry took from the cache is charged what it cost
//! when it was executed (found by its cache key in the workspace's records),
//! so an entry's time is what computing it from scratch took, not how long
//! this invocation waited.
//!
//! Batch file:
//! ```yaml
//! name: ablation                   # default: the file's stem
//! pipeline: ../pipeline.yaml       # default for entries (default: ./pipeline.yaml)
//! data_root: /data                 # relative dataset paths start here (default: the file's folder)
//! metrics_stage: metrics           # the stage whose metrics.json fills the tables
//! set: {synth.preset: tiny}        # overrides for every entry, `--set` syntax
//! entries:
//!   - name: full
//!   - name: no-dnormal
//!     set: {coarse.w_dnormal: 0, refine.w_dnormal: 0}
//!   - name: building
//!     dataset: {kind: mill19, path: mill19/building-pixsfm}
//!     set: {partition.block_dim: [4, 5]}
//! ```
//! Overrides apply in the order: batch `set`, entry `dataset`, entry `set`,
//! then `--set` from the command line.

use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, anyhow, bail};
use serde::de::{MapAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize};
use serde_json::Value;
use urbangs_artifacts::metrics::Metrics;

use crate::executor::Executor;
use crate::pipeline::{Override, Pipeline};
use crate::plan::Model;
use crate::progress::Progress;
use crate::record::{JobState, RunRecord, RunStatus};
use crate::run::{self, RunOptions};
use crate::signals;
use crate::stageinfo::StageInfos;
use crate::status;
use crate::workspace::{self, Workspace};

pub use crate::record::BatchTag;

pub const DEFAULT_METRICS_STAGE: &str = "metrics";

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct BatchFile {
    #[serde(default, deserialize_with = "de_opt_name")]
    name: Option<String>,
    #[serde(default)]
    pipeline: Option<PathBuf>,
    #[serde(default)]
    data_root: Option<PathBuf>,
    #[serde(default)]
    metrics_stage: Option<String>,
    #[serde(default)]
    set: Sets,
    entries: Vec<EntryFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct EntryFile {
    #[serde(deserialize_with = "de_name")]
    name: String,
    #[serde(default)]
    pipeline: Option<PathBuf>,
    #[serde(default)]
    dataset: Option<EntryDataset>,
    #[serde(default)]
    set: Sets,
    /// Free text carried into the report (e.g. where a setting comes from).
    #[serde(default)]
    note: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct EntryDataset {
    #[serde(default)]
    kind: Option<String>,
    #[serde(default)]
    path: Option<PathBuf>,
}

/// A `set:` mapping, `STAGE.PARAM: value`, in file order.
#[derive(Debug, Default)]
struct Sets(Vec<Override>);

impl<'de> Deserialize<'de> for Sets {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Sets;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a mapping of overrides like `coarse.w_dnormal: 0`")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Sets, A::Error> {
                let mut out: Vec<Override> = Vec::new();
                while let Some(key) = map.next_key::<String>()? {
                    let path: Vec<String> = key.trim().split('.').map(str::to_owned).collect();
                    if path.len() < 2 || path.iter().any(String::is_empty) {
                        return Err(serde::de::Error::custom(format!(
                            "override key '{key}' must be SECTION.NAME, e.g. coarse.w_dnormal"
                        )));
                    }
                    if out.iter().any(|o| o.path == path) {
                        return Err(serde::de::Error::custom(format!(
                            "override '{key}' is given twice"
                        )));
                    }
                    let value: Value = map.next_value()?;
                    out.push(Override { path, value });
                }
                Ok(Sets(out))
            }
        }
        d.deserialize_map(V)
    }
}

fn check_name(s: &str) -> Result<(), String> {
    if s.is_empty()
        || !s
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.' | '+'))
        || s.starts_with('.')
    {
        return Err(format!(
            "name '{s}' must be non-empty and use only letters, digits, '-', '_', '.', '+' (it names files)"
        ));
    }
    Ok(())
}

fn de_name<'de, D: Deserializer<'de>>(d: D) -> Result<String, D::Error> {
    let s = String::deserialize(d)?;
    check_name(&s).map_err(serde::de::Error::custom)?;
    Ok(s)
}

fn de_opt_name<'de, D: Deserializer<'de>>(d: D) -> Result<Option<String>, D::Error> {
    de_name(d).map(Some)
}

/// One entry, with its paths resolved and its overrides in order.
#[derive(Clone, Debug)]
pub struct Entry {
    pub name: String,
    pub pipeline: PathBuf,
    pub overrides: Vec<Override>,
    pub note: Option<String>,
}

#[derive(Clone, Debug)]
pub struct Batch {
    pub path: PathBuf,
    pub name: String,
    pub metrics_stage: String,
    pub entries: Vec<Entry>,
}

impl Override {
    /// `key=value` as `--set` takes it (value in JSON, which is YAML).
    pub fn display(&self) -> String {
        format!("{}={}", self.path.join("."), self.value)
    }
}

impl Batch {
    pub fn load(path: &Path, data_root: Option<&Path>) -> anyhow::Result<Batch> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read batch file {}", path.display()))?;
        Batch::parse(&text, path, data_root)
    }

    /// `data_root` (the command line's) wins over the file's.
    pub fn parse(text: &str, path: &Path, data_root: Option<&Path>) -> anyhow::Result<Batch> {
        // yaml_serde's message carries "at line L column C".
        let file: BatchFile =
            yaml_serde::from_str(text).map_err(|e| anyhow!("{}: {e}", path.display()))?;
        if file.entries.is_empty() {
            bail!("{}: `entries:` is empty", path.display());
        }
        let dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let cwd = std::env::current_dir().context("the current directory")?;
        let dir = cwd.join(dir);
        let root = match data_root {
            Some(r) => cwd.join(r),
            None => file
                .data_root
                .as_ref()
                .map_or_else(|| dir.clone(), |r| dir.join(r)),
        };
        let default_pipeline = file
            .pipeline
            .as_ref()
            .map_or_else(|| cwd.join("pipeline.yaml"), |p| dir.join(p));
        let mut entries: Vec<Entry> = Vec::with_capacity(file.entries.len());
        for (i, e) in file.entries.into_iter().enumerate() {
            if let Some(j) = entries.iter().position(|x| x.name == e.name) {
                bail!(
                    "{}: entry '{}' is defined twice (entries {} and {}); names label rows and records",
                    path.display(),
                    e.name,
                    j + 1,
                    i + 1
                );
            }
            let mut overrides = file.set.0.clone();
            if let Some(ds) = e.dataset {
                if let Some(k) = ds.kind {
                    overrides.push(Override {
                        path: vec!["dataset".into(), "kind".into()],
                        value: Value::String(k),
                    });
                }
                if let Some(p) = ds.path {
                    overrides.push(Override {
                        path: vec!["dataset".into(), "path".into()],
                        value: Value::String(root.join(p).display().to_string()),
                    });
                }
            }
            overrides.extend(e.set.0);
            entries.push(Entry {
                name: e.name,
                pipeline: e
                    .pipeline
                    .map_or_else(|| default_pipeline.clone(), |p| dir.join(p)),
                overrides,
                note: e.note,
            });
        }
        let name = match file.name {
            Some(n) => n,
            None => {
                let stem = path
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default();
                check_name(&stem).map_err(|e| {
                    anyhow!(
                        "{}: the batch is named after its file, but its {e}; set `name:`",
                        path.display()
                    )
                })?;
                stem
            }
        };
        Ok(Batch {
            path: path.to_owned(),
            name,
            metrics_stage: file
                .metrics_stage
                .unwrap_or_else(|| DEFAULT_METRICS_STAGE.into()),
            entries,
        })
    }
}

pub struct BatchOptions {
    pub workspace: Workspace,
    /// Report directory (default `<workspace>/batches/<name>/`).
    pub out: Option<PathBuf>,
    /// `--set` from the command line, applied to every entry last.
    pub set: Vec<Override>,
    /// Run only these entries (all when empty).
    pub only: Vec<String>,
    pub args: Vec<String>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EntryStatus {
    Ok,
    Failed,
    /// Not run: the batch was interrupted before it.
    NotRun,
}

/// What one stage (or fan-out item) of an entry cost when it was executed.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct JobCost {
    pub stage: String,
    pub item: Option<usize>,
    /// State in this entry's run: executed, cached, failed, blocked.
    pub state: JobState,
    pub key: Option<String>,
    /// From the record that executed this key (None: no record has it).
    pub wall_s: Option<f64>,
    pub peak_rss_kib: Option<u64>,
    /// The run that executed it.
    pub executed_in: Option<String>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EntryResult {
    pub name: String,
    pub status: EntryStatus,
    pub error: Option<String>,
    pub note: Option<String>,
    pub pipeline: PathBuf,
    /// The overrides in the order applied, `key=value`.
    pub overrides: Vec<String>,
    pub run_id: Option<String>,
    pub run_record: Option<PathBuf>,
    pub metrics_dir: Option<PathBuf>,
    pub metrics: Option<Metrics>,
    pub jobs: Vec<JobCost>,
    /// Wall time of this entry in this invocation (cached stages cost ~0).
    pub this_run_wall_s: Option<f64>,
}

impl EntryResult {
    /// Sum of the stage wall times: the entry's cost from scratch. None if
    /// some stage's cost is unknown.
    pub fn total_wall_s(&self) -> Option<f64> {
        let ran: Vec<&JobCost> = self
            .jobs
            .iter()
            .filter(|j| matches!(j.state, JobState::Executed | JobState::Cached))
            .collect();
        if ran.is_empty() {
            return None;
        }
        ran.iter().map(|j| j.wall_s).sum()
    }

    /// The largest peak RSS of any stage, and that stage's label.
    pub fn peak_rss(&self) -> Option<(u64, String)> {
        self.jobs
            .iter()
            .filter_map(|j| j.peak_rss_kib.map(|k| (k, label(&j.stage, j.item))))
            .max_by_key(|(k, _)| *k)
    }
}

fn last_log_line(path: &Path) -> Option<String> {
    let text = std::fs::read_to_string(path).ok()?;
    text.lines()
        .rev()
        .map(str::trim)
        .find(|l| !l.is_empty())
        .map(str::to_owned)
}

fn label(stage: &str, item: Option<usize>) -> String {
    match item {
        Some(i) => format!("{stage}[{i}]"),
        None => stage.to_owned(),
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct BatchReport {
    pub batch: String,
    pub batch_id: String,
    pub file: PathBuf,
    pub workspace: PathBuf,
    pub started_unix: f64,
    pub finished_unix: f64,
    pub entries: Vec<EntryResult>,
}

pub struct BatchOutcome {
    pub report: BatchReport,
    pub out_dir: PathBuf,
    pub interrupted: bool,
}

impl BatchOutcome {
    pub fn any_failed(&self) -> bool {
        self.report
            .entries
            .iter()
            .any(|e| e.status != EntryStatus::Ok)
    }
}

/// The entries `--only` selects, or an error naming the unknown ones.
pub fn select<'a>(batch: &'a Batch, only: &[String]) -> anyhow::Result<Vec<&'a Entry>> {
    if only.is_empty() {
        return Ok(batch.entries.iter().collect());
    }
    for o in only {
        if !batch.entries.iter().any(|e| &e.name == o) {
            bail!(
                "--only {o}: {} has no entry '{o}' (entries: {})",
                batch.path.display(),
                batch
                    .entries
                    .iter()
                    .map(|e| e.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
    }
    Ok(batch
        .entries
        .iter()
        .filter(|e| only.contains(&e.name))
        .collect())
}

fn entry_pipeline(entry: &Entry, cli: &[Override]) -> anyhow::Result<Pipeline> {
    let mut o = entry.overrides.clone();
    o.extend(cli.iter().cloned());
    Pipeline::load(&entry.pipeline, &o)
}

/// `--dry-run`: per entry, what `urbangs run --dry-run` would print.
/// Returns the names of the entries that cannot run as configured.
pub fn dry_run(batch: &Batch, opts: &BatchOptions) -> anyhow::Result<Vec<String>> {
    let mut infos = StageInfos::default();
    let mut bad = Vec::new();
    for entry in select(batch, &opts.only)? {
        println!("== {} ({})", entry.name, entry.pipeline.display());
        let prepared = entry_pipeline(entry, &opts.set).and_then(|p| {
            let model = Model::prepare(&p, &opts.workspace, &mut infos)?;
            let n = p.stages.len();
            let needed = p.needed(None);
            let forced = vec![false; n];
            let d = status::print_dry_run(&model, &needed, &forced);
            println!("   {} job(s) or stage(s) would run", d.would_run);
            Ok(d.errors)
        });
        match prepared {
            Ok(0) => {}
            Ok(_) => bad.push(entry.name.clone()),
            Err(e) => {
                println!("   error: {e:#}");
                bad.push(entry.name.clone());
            }
        }
    }
    println!(
        "dry run: a stage two entries configure identically runs once; its key is known only once its inputs exist"
    );
    Ok(bad)
}

/// Runs every selected entry (a failed one does not stop the others), then
/// writes the report. The caller holds the workspace lock and has installed
/// the signal handlers. `make_exec` gives each entry a fresh executor.
pub fn run_batch(
    batch: &Batch,
    opts: &BatchOptions,
    make_exec: &mut dyn FnMut() -> anyhow::Result<Box<dyn Executor>>,
    progress: &mut Progress,
) -> anyhow::Result<BatchOutcome> {
    let ws = &opts.workspace;
    let selected = select(batch, &opts.only)?;
    let batch_id = workspace::new_run_id();
    let started_unix = workspace::unix_now();
    let mut infos = StageInfos::default();
    let mut results: Vec<EntryResult> = selected
        .iter()
        .map(|e| EntryResult {
            name: e.name.clone(),
            status: EntryStatus::NotRun,
            error: None,
            note: e.note.clone(),
            pipeline: e.pipeline.clone(),
            overrides: e
                .overrides
                .iter()
                .chain(&opts.set)
                .map(Override::display)
                .collect(),
            run_id: None,
            run_record: None,
            metrics_dir: None,
            metrics: None,
            jobs: vec![],
            this_run_wall_s: None,
        })
        .collect();

    // Check every entry before running any, so a typo in the last entry's
    // overrides shows at once instead of after hours of the first ones.
    let mut pipelines: Vec<Option<Pipeline>> = Vec::with_capacity(selected.len());
    for (entry, r) in selected.iter().zip(results.iter_mut()) {
        let checked = entry_pipeline(entry, &opts.set).and_then(|p| {
            Model::prepare(&p, ws, &mut infos)?;
            p.stage_index(&batch.metrics_stage).map_err(|_| {
                anyhow!(
                    "{}: no stage '{}' produces the metrics the batch tables need (set `metrics_stage:` in {})",
                    p.path.display(),
                    batch.metrics_stage,
                    batch.path.display()
                )
            })?;
            Ok(p)
        });
        match checked {
            Ok(p) => pipelines.push(Some(p)),
            Err(e) => {
                let msg = format!("{e:#}");
                progress.line(&format!(
                    "[batch {}] entry '{}' cannot run: {msg}",
                    batch.name, entry.name
                ));
                r.status = EntryStatus::Failed;
                r.error = Some(msg);
                pipelines.push(None);
            }
        }
    }

    let mut interrupted = false;
    let n = selected.len();
    for (i, (entry, p)) in selected.iter().zip(&pipelines).enumerate() {
        let Some(p) = p else { continue };
        if signals::received().is_some() {
            interrupted = true;
            break;
        }
        let r = &mut results[i];
        progress.line(&format!(
            "[batch {}] entry {}/{n} '{}': {}{}",
            batch.name,
            i + 1,
            entry.name,
            entry.pipeline.display(),
            if r.overrides.is_empty() {
                String::new()
            } else {
                format!(" with {}", r.overrides.join(" "))
            }
        ));
        let t0 = Instant::now();
        let outcome = (|| -> anyhow::Result<_> {
            let model = Model::prepare(p, ws, &mut infos)?;
            let run_opts = RunOptions {
                needed: p.needed(None),
                forced: vec![false; p.stages.len()],
                args: opts.args.clone(),
                batch: Some(BatchTag {
                    batch: batch.name.clone(),
                    entry: entry.name.clone(),
                    batch_id: batch_id.clone(),
                }),
            };
            let mut exec = make_exec()?;
            run::run(&model, &run_opts, exec.as_mut(), progress)
        })();
        r.this_run_wall_s = Some(t0.elapsed().as_secs_f64());
        let outcome = match outcome {
            Ok(o) => o,
            Err(e) => {
                r.status = EntryStatus::Failed;
                r.error = Some(format!("{e:#}"));
                continue;
            }
        };
        r.run_record = Some(outcome.record_path.clone());
        let record: RunRecord = std::fs::read_to_string(&outcome.record_path)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .ok_or_else(|| anyhow!("cannot read back {}", outcome.record_path.display()))?;
        r.run_id = Some(record.run_id.clone());
        match outcome.status {
            RunStatus::Ok => {
                let dir = record
                    .jobs
                    .iter()
                    .find(|j| j.stage == batch.metrics_stage && j.item.is_none())
                    .and_then(|j| j.artifact.clone());
                match dir {
                    None => {
                        r.status = EntryStatus::Failed;
                        r.error = Some(format!(
                            "the run has no artifact of stage '{}'",
                            batch.metrics_stage
                        ));
                    }
                    Some(d) => match Metrics::read(&d) {
                        Ok(m) => {
                            r.status = EntryStatus::Ok;
                            r.metrics = Some(m);
                            r.metrics_dir = Some(d);
                        }
                        Err(e) => {
                            r.status = EntryStatus::Failed;
                            r.error = Some(format!(
                                "stage '{}' did not leave readable metrics: {e}",
                                batch.metrics_stage
                            ));
                        }
                    },
                }
            }
            RunStatus::Interrupted => {
                interrupted = true;
                r.status = EntryStatus::Failed;
                r.error = Some("interrupted".into());
                break;
            }
            RunStatus::Failed | RunStatus::Running => {
                r.status = EntryStatus::Failed;
                let firsts: Vec<String> = record
                    .jobs
                    .iter()
                    .filter(|j| j.state == JobState::Failed)
                    .map(|j| {
                        let mut msg = format!(
                            "{}: {}",
                            label(&j.stage, j.item),
                            j.error.as_deref().unwrap_or("failed")
                        );
                        // The stage's own message is the last line of its log.
                        if let Some(last) = j.log.as_deref().and_then(last_log_line) {
                            msg += &format!(" (last log line: {last})");
                        }
                        msg
                    })
                    .collect();
                r.error = Some(if firsts.is_empty() {
                    format!("the run failed; see {}", outcome.record_path.display())
                } else {
                    firsts.join("; ")
                });
            }
        }
    }

    fill_costs(ws, &mut results);
    let report = BatchReport {
        batch: batch.name.clone(),
        batch_id,
        file: batch.path.clone(),
        workspace: ws.root.clone(),
        started_unix,
        finished_unix: workspace::unix_now(),
        entries: results,
    };
    let out_dir = opts
        .out
        .clone()
        .unwrap_or_else(|| ws.root.join("batches").join(&batch.name));
    write_report(&report, &out_dir)?;
    let ok = report
        .entries
        .iter()
        .filter(|e| e.status == EntryStatus::Ok)
        .count();
    progress.line(&format!(
        "[batch {}] {ok} of {} entries ok; report {}",
        batch.name,
        report.entries.len(),
        out_dir.join(REPORT_MD).display()
    ));
    Ok(BatchOutcome {
        report,
        out_dir,
        interrupted,
    })
}

/// What a job cost where it executed: wall seconds, peak RSS (KiB), run id.
type ExecutedCost = (Option<f64>, Option<u64>, String);

/// Charges every job of every entry what it cost in the run that executed
/// its key (the latest such run).
fn fill_costs(ws: &Workspace, results: &mut [EntryResult]) {
    let records = RunRecord::load_all(&ws.runs());
    // Keyed by (stage, cache key).
    let mut executed: HashMap<(String, String), ExecutedCost> = HashMap::new();
    for rec in &records {
        for j in &rec.jobs {
            if let (JobState::Executed, Some(k)) = (j.state, &j.key) {
                executed.insert(
                    (j.stage.clone(), k.clone()),
                    (j.wall_s, j.peak_rss_kib, rec.run_id.clone()),
                );
            }
        }
    }
    for r in results.iter_mut() {
        let Some(run_id) = &r.run_id else { continue };
        let Some(rec) = records.iter().find(|x| &x.run_id == run_id) else {
            continue;
        };
        r.jobs = rec
            .jobs
            .iter()
            .map(|j| {
                let mut c = JobCost {
                    stage: j.stage.clone(),
                    item: j.item,
                    state: j.state,
                    key: j.key.clone(),
                    wall_s: None,
                    peak_rss_kib: None,
                    executed_in: None,
                };
                match j.state {
                    JobState::Executed
                    | JobState::Failed
                    | JobState::Running
                    | JobState::Interrupted => {
                        c.wall_s = j.wall_s;
                        c.peak_rss_kib = j.peak_rss_kib;
                        c.executed_in = Some(run_id.clone());
                    }
                    JobState::Cached => {
                        if let Some((w, p, id)) = j
                            .key
                            .as_ref()
                            .and_then(|k| executed.get(&(j.stage.clone(), k.clone())))
                        {
                            c.wall_s = *w;
                            c.peak_rss_kib = *p;
                            c.executed_in = Some(id.clone());
                        }
                    }
                    JobState::Blocked => {}
                }
                c
            })
            .collect();
    }
}

pub const REPORT_MD: &str = "report.md";
pub const RENDERING_CSV: &str = "rendering.csv";
pub const GEOMETRY_CSV: &str = "geometry.csv";
pub const EFFICIENCY_CSV: &str = "efficiency.csv";
pub const STAGES_CSV: &str = "stages.csv";
pub const BATCH_JSON: &str = "batch.json";

fn cell(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "—".to_string(), |x| format!("{x:.digits$}"))
}

fn csv_num(v: Option<f64>) -> String {
    // `{}` of an f64 is the shortest text that parses back to the same bits.
    v.map_or_else(String::new, |x| format!("{x}"))
}

fn csv_int(v: Option<u64>) -> String {
    v.map_or_else(String::new, |x| x.to_string())
}

fn md_escape(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

/// The row label: the name, and for a failed entry the reason, shortened.
fn row_label(e: &EntryResult) -> String {
    match (&e.status, &e.error) {
        (EntryStatus::Ok, _) => md_escape(&e.name),
        (EntryStatus::NotRun, _) => format!("{} (not run: interrupted)", md_escape(&e.name)),
        (EntryStatus::Failed, err) => {
            let err = err.as_deref().unwrap_or("failed");
            let short: String = err.chars().take(120).collect();
            let more = if short.len() < err.len() { "…" } else { "" };
            format!(
                "{} (**failed**: {}{more})",
                md_escape(&e.name),
                md_escape(&short)
            )
        }
    }
}

fn m(e: &EntryResult) -> Option<&Metrics> {
    e.metrics.as_ref()
}

/// Stage labels (fan-out items folded into their stage), in first-seen order.
fn stage_columns(entries: &[EntryResult]) -> Vec<String> {
    let mut cols: Vec<String> = Vec::new();
    for e in entries {
        for j in &e.jobs {
            if !cols.contains(&j.stage) {
                cols.push(j.stage.clone());
            }
        }
    }
    cols
}

/// A stage's wall time (summed over fan-out items) and peak RSS (max) in an
/// entry; None where unknown.
fn stage_cost(e: &EntryResult, stage: &str) -> (Option<f64>, Option<u64>) {
    let jobs: Vec<&JobCost> = e
        .jobs
        .iter()
        .filter(|j| j.stage == stage && matches!(j.state, JobState::Executed | JobState::Cached))
        .collect();
    if jobs.is_empty() {
        return (None, None);
    }
    let wall = jobs.iter().map(|j| j.wall_s).sum::<Option<f64>>();
    let peak = jobs.iter().filter_map(|j| j.peak_rss_kib).max();
    (wall, peak)
}

pub fn markdown(report: &BatchReport) -> String {
    let es = &report.entries;
    let mut s = format!("# Batch `{}`\n\n", report.batch);
    s += "## Rendering (test views)\n\n| Entry | SSIM ↑ | PSNR ↑ | LPIPS ↓ |\n| --- | ---: | ---: | ---: |\n";
    for e in es {
        s += &format!(
            "| {} | {} | {} | {} |\n",
            row_label(e),
            cell(m(e).and_then(|m| m.ssim), 3),
            cell(m(e).and_then(|m| m.psnr), 2),
            cell(m(e).and_then(|m| m.lpips), 3),
        );
    }
    s += "\n## Geometry (mesh vs GT points)\n\n| Entry | P ↑ | R ↑ | F1 ↑ | dTau |\n| --- | ---: | ---: | ---: | ---: |\n";
    for e in es {
        s += &format!(
            "| {} | {} | {} | {} | {} |\n",
            row_label(e),
            cell(m(e).and_then(|m| m.precision), 3),
            cell(m(e).and_then(|m| m.recall), 3),
            cell(m(e).and_then(|m| m.f1), 3),
            cell(m(e).and_then(|m| m.dtau), 3),
        );
    }
    s += "\n## Efficiency\n\n| Entry | #GS (M) | Size (MB) | Peak RSS (MB) | Peak stage | Time (min) |\n| --- | ---: | ---: | ---: | --- | ---: |\n";
    for e in es {
        let peak = e.peak_rss();
        s += &format!(
            "| {} | {} | {} | {} | {} | {} |\n",
            row_label(e),
            cell(
                m(e).and_then(|m| m.num_gaussians).map(|n| n as f64 / 1e6),
                3
            ),
            cell(m(e).and_then(|m| m.model_bytes).map(|b| b as f64 / 1e6), 1),
            cell(peak.as_ref().map(|(k, _)| *k as f64 / 1024.0), 0),
            peak.as_ref().map_or("—".into(), |(_, l)| l.clone()),
            cell(e.total_wall_s().map(|w| w / 60.0), 2),
        );
    }
    let cols = stage_columns(es);
    s += "\n## Stage costs (wall s / peak RSS MB; fan-out stages: summed time, largest peak)\n\n| Entry |";
    for c in &cols {
        s += &format!(" {c} |");
    }
    s += "\n| --- |";
    for _ in &cols {
        s += " ---: |";
    }
    s.push('\n');
    for e in es {
        s += &format!("| {} |", md_escape(&e.name));
        for c in &cols {
            let (w, p) = stage_cost(e, c);
            s += &format!(
                " {} / {} |",
                cell(w, 1),
                cell(p.map(|k| k as f64 / 1024.0), 0)
            );
        }
        s.push('\n');
    }
    s += "\nTime and memory are those of the run that executed each stage (from the run records; a \
          stage shared with another entry or cached from an earlier run is charged its original cost). \
          Peak RSS is per stage process (`wait4`), not summed over stages running at once.\n";
    let failed: Vec<&EntryResult> = es.iter().filter(|e| e.status != EntryStatus::Ok).collect();
    if !failed.is_empty() {
        s += "\n## Failed entries\n\n";
        for e in failed {
            s += &format!(
                "* `{}`: {}\n",
                e.name,
                md_escape(e.error.as_deref().unwrap_or("not run (interrupted)"))
            );
        }
    }
    s += "\n## Entries\n\n| Entry | Pipeline | Overrides | Run | Note |\n| --- | --- | --- | --- | --- |\n";
    for e in es {
        s += &format!(
            "| {} | `{}` | {} | {} | {} |\n",
            md_escape(&e.name),
            e.pipeline.display(),
            if e.overrides.is_empty() {
                "—".into()
            } else {
                e.overrides
                    .iter()
                    .map(|o| format!("`{}`", md_escape(o)))
                    .collect::<Vec<_>>()
                    .join(" ")
            },
            e.run_id.as_deref().unwrap_or("—"),
            md_escape(e.note.as_deref().unwrap_or("")),
        );
    }
    s
}

fn status_str(s: EntryStatus) -> &'static str {
    match s {
        EntryStatus::Ok => "ok",
        EntryStatus::Failed => "failed",
        EntryStatus::NotRun => "not_run",
    }
}

fn csv_table(header: &[&str], rows: Vec<Vec<String>>) -> anyhow::Result<Vec<u8>> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(header)?;
    for r in rows {
        w.write_record(&r)?;
    }
    w.into_inner().map_err(|e| anyhow!("{e}"))
}

fn lead(e: &EntryResult) -> Vec<String> {
    vec![
        e.name.clone(),
        status_str(e.status).into(),
        e.error.clone().unwrap_or_default(),
    ]
}

/// The CSV files: full-precision values, empty where absent.
pub fn csv_files(report: &BatchReport) -> anyhow::Result<BTreeMap<&'static str, Vec<u8>>> {
    let es = &report.entries;
    let mut files = BTreeMap::new();
    files.insert(
        RENDERING_CSV,
        csv_table(
            &["entry", "status", "error", "ssim", "psnr", "lpips"],
            es.iter()
                .map(|e| {
                    let mut r = lead(e);
                    r.extend([
                        csv_num(m(e).and_then(|m| m.ssim)),
                        csv_num(m(e).and_then(|m| m.psnr)),
                        csv_num(m(e).and_then(|m| m.lpips)),
                    ]);
                    r
                })
                .collect(),
        )?,
    );
    files.insert(
        GEOMETRY_CSV,
        csv_table(
            &[
                "entry",
                "status",
                "error",
                "precision",
                "recall",
                "f1",
                "dtau",
            ],
            es.iter()
                .map(|e| {
                    let mut r = lead(e);
                    r.extend([
                        csv_num(m(e).and_then(|m| m.precision)),
                        csv_num(m(e).and_then(|m| m.recall)),
                        csv_num(m(e).and_then(|m| m.f1)),
                        csv_num(m(e).and_then(|m| m.dtau)),
                    ]);
                    r
                })
                .collect(),
        )?,
    );
    files.insert(
        EFFICIENCY_CSV,
        csv_table(
            &[
                "entry",
                "status",
                "error",
                "num_gaussians",
                "model_bytes",
                "peak_rss_kib",
                "peak_stage",
                "total_wall_s",
                "this_run_wall_s",
            ],
            es.iter()
                .map(|e| {
                    let peak = e.peak_rss();
                    let mut r = lead(e);
                    r.extend([
                        csv_int(m(e).and_then(|m| m.num_gaussians)),
                        csv_int(m(e).and_then(|m| m.model_bytes)),
                        csv_int(peak.as_ref().map(|(k, _)| *k)),
                        peak.map(|(_, l)| l).unwrap_or_default(),
                        csv_num(e.total_wall_s()),
                        csv_num(e.this_run_wall_s),
                    ]);
                    r
                })
                .collect(),
        )?,
    );
    files.insert(
        STAGES_CSV,
        csv_table(
            &[
                "entry",
                "stage",
                "item",
                "state",
                "key",
                "wall_s",
                "peak_rss_kib",
                "executed_in",
            ],
            es.iter()
                .flat_map(|e| {
                    e.jobs.iter().map(|j| {
                        vec![
                            e.name.clone(),
                            j.stage.clone(),
                            j.item.map(|i| i.to_string()).unwrap_or_default(),
                            serde_json::to_value(j.state)
                                .ok()
                                .and_then(|v| v.as_str().map(str::to_owned))
                                .unwrap_or_default(),
                            j.key.clone().unwrap_or_default(),
                            csv_num(j.wall_s),
                            csv_int(j.peak_rss_kib),
                            j.executed_in.clone().unwrap_or_default(),
                        ]
                    })
                })
                .collect(),
        )?,
    );
    Ok(files)
}

/// Writes each file to a temporary name and renames it into place, so a
/// reader never sees half a table.
fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let tmp = path.with_extension(format!(
        "{}.tmp-{}",
        path.extension()
            .map(|e| e.to_string_lossy())
            .unwrap_or_default(),
        std::process::id()
    ));
    std::fs::write(&tmp, bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))
}

pub fn write_report(report: &BatchReport, dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    write_atomic(&dir.join(REPORT_MD), markdown(report).as_bytes())?;
    for (name, bytes) in csv_files(report)? {
        write_atomic(&dir.join(name), &bytes)?;
    }
    write_atomic(
        &dir.join(BATCH_JSON),
        serde_json::to_string_pretty(report)?.as_bytes(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> anyhow::Result<Batch> {
        Batch::parse(text, Path::new("/b/ablation.yaml"), None)
    }

    #[test]
    fn overrides_keep_their_order_and_paths_resolve() {
        let b = parse(
            "pipeline: ../pipeline.yaml\ndata_root: /data\nset: {synth.preset: tiny}\nentries:\n  - name: a\n  - name: b\n    dataset: {kind: colmap, path: x/y}\n    set: {coarse.w_dnormal: 0, partition.block_dim: [2, 2]}\n",
        )
        .unwrap();
        assert_eq!(b.name, "ablation");
        assert_eq!(b.metrics_stage, "metrics");
        assert_eq!(b.entries[0].pipeline, Path::new("/b/../pipeline.yaml"));
        let shown: Vec<String> = b.entries[1]
            .overrides
            .iter()
            .map(Override::display)
            .collect();
        assert_eq!(
            shown,
            [
                "synth.preset=\"tiny\"",
                "dataset.kind=\"colmap\"",
                "dataset.path=\"/data/x/y\"",
                "coarse.w_dnormal=0",
                "partition.block_dim=[2,2]"
            ]
        );
    }

    #[test]
    fn malformed_files_say_where() {
        let e = parse("entries:\n  - name: a\n    sett: {}\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("unknown field `sett`") && e.contains("line 3"),
            "{e}"
        );
        let e = parse("entries:\n  - name: a\n    set: {coarse: 0}\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("must be SECTION.NAME") && e.contains("line 3"),
            "{e}"
        );
        let e = parse("entries:\n  - name: 'a b'\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("only letters") && e.contains("line 2"), "{e}");
        let e = parse("entries:\n  - name: a\n  - name: a\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("'a' is defined twice (entries 1 and 2)"), "{e}");
        let e = parse("entries: []\n").unwrap_err().to_string();
        assert!(e.contains("`entries:` is empty"), "{e}");
        let e = parse("name: x\n").unwrap_err().to_string();
        assert!(e.contains("missing field `entries`"), "{e}");
    }
}
