//! The harness every `urbangs-<stage>` binary shares.
//!
//! A stage is a [`Stage`] impl: its parameters are one `clap::Args` struct
//! that is also `serde`, so the same definition gives hand-run flags
//! (`urbangs-synth --preset tiny --out DIR`), the runner's `--spec` JSON,
//! the defaults (`--describe` prints them as JSON, which is how the runner
//! validates param keys in `pipeline.yaml`), and the canonical params that
//! go into cache keys. [`stage_main`] does the rest: reads the spec or the
//! flags, verifies the input artifacts against their manifests, sets up
//! progress events, runs the stage, writes the manifest, and — when run by
//! hand — publishes the output directory atomically.
//!
//! A hand-run stage never deletes what it did not make: `--out` must be
//! absent, empty, or an earlier output of the same stage (its manifest says
//! so); anything else needs `--force`, and an `--out` that is, contains or
//! lies inside one of the stage's inputs is refused even then.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, anyhow, bail};
use clap::{Arg, ArgAction, ArgMatches, Args, Command, FromArgMatches};
use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::Value;
use urbangs_artifacts::manifest::{ArtifactWriter, MANIFEST_FILE, Manifest, Producer};
use urbangs_artifacts::protocol::{EventSink, FanoutItem, InputRef, StageSpec};

pub mod geometry;
pub mod images;
pub mod report;
pub mod train;
pub mod view;

/// A named input a stage consumes.
#[derive(Clone, Copy, Debug)]
pub struct InputDecl {
    pub name: &'static str,
    pub help: &'static str,
    pub required: bool,
}

pub trait Stage {
    /// Executable suffix: `urbangs-<NAME>`.
    const NAME: &'static str;
    const ABOUT: &'static str;
    const INPUTS: &'static [InputDecl];
    /// Kind and schema version of the artifact this stage writes.
    const OUTPUT_KIND: &'static str;
    const OUTPUT_SCHEMA: u32;
    /// Files (relative to the output directory) every complete output
    /// contains. The harness refuses to finish without them and the runner
    /// refuses to publish without them.
    const OUTPUTS: &'static [&'static str] = &[];
    type Params: Args + FromArgMatches + Serialize + DeserializeOwned + Clone;
    /// Left out of `urbangs stages` and the generated parameter reference
    /// (test doubles).
    const HIDDEN: bool = false;

    /// Refuses parameter values the stage cannot honour (out of range,
    /// contradictory), before any input is read. The runner asks every
    /// stage this up front (`--check-params`), so a bad value fails the
    /// whole run at once instead of hours into it.
    fn validate(_params: &Self::Params) -> anyhow::Result<()> {
        Ok(())
    }

    fn run(ctx: &mut StageContext, params: &Self::Params) -> anyhow::Result<()>;

    /// External programs the stage drives, name → version. They are part
    /// of the stage's identity: `--describe` reports them and the runner
    /// puts them in the cache key, so another version of a tool reruns
    /// the stage.
    fn tools() -> BTreeMap<String, String> {
        BTreeMap::new()
    }
}

/// What a running stage sees: its inputs, output and work directories, its
/// fan-out item, and the event stream.
pub struct StageContext {
    pub spec: StageSpec,
    pub events: EventSink,
    /// Fan-out lists to publish in the manifest (`foreach: <stage>.<list>`).
    pub lists: BTreeMap<String, Vec<Value>>,
    /// Output files (relative paths) left out of the content hash.
    volatile: Vec<String>,
}

/// Where a stage's run-dependent values (wall times, peak memory) go: a
/// volatile file, so an identical rerun publishes an identical artifact.
pub const TIMINGS_FILE: &str = "timings.json";

impl StageContext {
    /// Marks an output file (relative to the output directory) as volatile:
    /// verified, but not part of the artifact's content hash.
    pub fn mark_volatile(&mut self, rel: &str) {
        if !self.volatile.iter().any(|v| v == rel) {
            self.volatile.push(rel.to_owned());
        }
    }

    /// Writes [`TIMINGS_FILE`] and marks it volatile (wall times, rates and
    /// [`peak_rss_bytes`] differ between runs of the same work).
    pub fn write_timings(&mut self, timings: &Value) -> anyhow::Result<()> {
        let path = self.out_dir().join(TIMINGS_FILE);
        std::fs::write(&path, serde_json::to_string_pretty(timings)?)
            .with_context(|| format!("writing {}", path.display()))?;
        self.mark_volatile(TIMINGS_FILE);
        Ok(())
    }

    pub fn out_dir(&self) -> &Path {
        &self.spec.out_dir
    }

    pub fn work_dir(&self) -> &Path {
        &self.spec.work_dir
    }

    pub fn has_input(&self, name: &str) -> bool {
        self.spec.inputs.contains_key(name)
    }

    /// The single artifact directory wired to input `name`.
    pub fn input(&self, name: &str) -> anyhow::Result<&Path> {
        match self.spec.inputs.get(name) {
            Some(InputRef::One(p)) => Ok(p),
            Some(InputRef::Many(v)) if v.len() == 1 => Ok(&v[0]),
            Some(InputRef::Many(v)) => bail!(
                "input '{name}' is a list of {} artifacts, stage {} expects one",
                v.len(),
                self.spec.stage
            ),
            None => bail!(
                "stage {} needs input '{name}' (pass --{name} DIR, or wire it in pipeline.yaml)",
                self.spec.stage
            ),
        }
    }

    /// All artifact directories wired to input `name` (a fan-in).
    pub fn input_list(&self, name: &str) -> anyhow::Result<Vec<PathBuf>> {
        match self.spec.inputs.get(name) {
            Some(InputRef::One(p)) => Ok(vec![p.clone()]),
            Some(InputRef::Many(v)) => Ok(v.clone()),
            None => bail!("stage {} needs input '{name}'", self.spec.stage),
        }
    }

    pub fn item(&self) -> Option<&FanoutItem> {
        self.spec.item.as_ref()
    }

    /// GPU slot the executor assigned (`resources: {gpus: 1}`), if any.
    pub fn device(&self) -> Option<usize> {
        self.spec.device
    }

    /// A pool of [`Self::threads`] threads to run the stage's work in.
    pub fn thread_pool(&self) -> anyhow::Result<rayon::ThreadPool> {
        Ok(rayon::ThreadPoolBuilder::new()
            .num_threads(self.threads())
            .build()?)
    }

    /// Threads the stage may use (the executor's hint, else all cores).
    pub fn threads(&self) -> usize {
        self.spec.threads.unwrap_or_else(|| {
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1)
        })
    }
}

fn command<S: Stage>() -> Command {
    let mut cmd = Command::new(format!("urbangs-{}", S::NAME))
        .about(S::ABOUT)
        .version(env!("CARGO_PKG_VERSION"))
        .arg(
            Arg::new("spec")
                .long("spec")
                .value_name("SPEC.json")
                .help("Run as the runner does, from a stage spec (other flags are ignored)"),
        )
        .arg(
            Arg::new("describe")
                .long("describe")
                .action(ArgAction::SetTrue)
                .help("Print the stage's inputs and parameter defaults as JSON and exit"),
        )
        .arg(
            Arg::new("check-params")
                .long("check-params")
                .value_name("JSON")
                .help("Check parameters (a JSON object over the defaults) and exit: 0 if the stage accepts them, 2 with the reason if not"),
        )
        .arg(
            Arg::new("out")
                .long("out")
                .value_name("DIR")
                .help("Output artifact directory (written atomically)"),
        )
        .arg(
            Arg::new("work-dir")
                .long("work-dir")
                .value_name("DIR")
                .help("Directory for resumable state (default: <out>.work)"),
        )
        .arg(
            Arg::new("force")
                .long("force")
                .action(ArgAction::SetTrue)
                .help("Replace an --out that is not an earlier output of this stage"),
        );
    for input in S::INPUTS {
        cmd = cmd.arg(
            Arg::new(input.name)
                .long(input.name)
                .value_name("DIR")
                .num_args(1..)
                .help(input.help),
        );
    }
    S::Params::augment_args(cmd)
}

/// Peak resident set size of this process in bytes (Linux `VmHWM`), for
/// a stage's timings.
pub fn peak_rss_bytes() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// Parameter defaults as JSON, taken from the clap definitions so there is
/// exactly one place a default is written.
pub fn default_params<S: Stage>() -> anyhow::Result<Value> {
    let m = S::Params::augment_args(Command::new("defaults"))
        .try_get_matches_from(["defaults"])
        .map_err(|e| anyhow!("stage {} has a parameter without a default: {e}", S::NAME))?;
    let p = S::Params::from_arg_matches(&m)?;
    Ok(serde_json::to_value(p)?)
}

/// Overlays `given` on the defaults, refusing unknown keys by name.
pub fn resolve_params<S: Stage>(given: &Value) -> anyhow::Result<S::Params> {
    let defaults = default_params::<S>()?;
    let mut merged = defaults.clone();
    if let (Value::Object(base), Value::Object(over)) = (&mut merged, given) {
        for (k, v) in over {
            if !base.contains_key(k) {
                let known: Vec<_> = base.keys().cloned().collect();
                bail!(
                    "stage {} has no parameter '{k}'; it accepts: {}",
                    S::NAME,
                    known.join(", ")
                );
            }
            base.insert(k.clone(), v.clone());
        }
    } else if !given.is_null() {
        bail!("parameters of stage {} must be a mapping", S::NAME);
    }
    serde_path_to_error::deserialize(merged).map_err(|e| {
        let mut key = e.path().to_string();
        if key.is_empty() || key == "." {
            // Inside a flattened engine configuration the path is lost:
            // the culprit is the given key that fails on its own.
            key = culprit::<S>(&defaults, given).unwrap_or(key);
        }
        let value = given
            .get(&key)
            .map_or_else(String::new, |v| format!(" = {v}"));
        anyhow!(
            "stage {} parameter '{key}'{value}: {}",
            S::NAME,
            e.into_inner()
        )
    })
}

/// The key of `given` whose value alone makes the defaults fail to
/// deserialise.
fn culprit<S: Stage>(defaults: &Value, given: &Value) -> Option<String> {
    let Value::Object(over) = given else {
        return None;
    };
    over.iter()
        .find(|(k, v)| {
            let mut one = defaults.clone();
            one[k.as_str()] = (*v).clone();
            serde_json::from_value::<S::Params>(one).is_err()
        })
        .map(|(k, _)| k.clone())
}

/// One parameter as the reference documents it: its key, flag, kind of
/// value, default and help, all from the clap definition.
fn param_docs<S: Stage>(defaults: &Value) -> Vec<Value> {
    let cmd = S::Params::augment_args(Command::new("docs"));
    cmd.get_arguments()
        .filter(|a| a.get_long().is_some())
        .map(|a| {
            let key = a.get_id().as_str().to_owned();
            let default = defaults.get(&key).cloned().unwrap_or(Value::Null);
            let choices: Vec<String> = a
                .get_possible_values()
                .iter()
                .filter(|v| !v.is_hide_set())
                .map(|v| v.get_name().to_owned())
                .collect();
            let kind = match (&default, choices.is_empty()) {
                (_, false) => "choice",
                (Value::Bool(_), _) => "bool",
                (Value::Number(n), _) if n.is_f64() => "number",
                (Value::Number(_), _) => "integer",
                (Value::String(_), _) => "string",
                (Value::Array(_), _) => "list",
                _ => "optional",
            };
            serde_json::json!({
                "name": key,
                "flag": format!("--{}", a.get_long().expect("filtered")),
                "type": kind,
                "default": default,
                "choices": choices,
                "env": a.get_env().map(|e| e.to_string_lossy().into_owned()),
                "help": a.get_help().map(|h| h.to_string()).unwrap_or_default(),
            })
        })
        .collect()
}

fn describe<S: Stage>() -> anyhow::Result<Value> {
    let inputs: Vec<Value> = S::INPUTS
        .iter()
        .map(|i| serde_json::json!({"name": i.name, "required": i.required, "help": i.help}))
        .collect();
    let params = default_params::<S>()?;
    Ok(serde_json::json!({
        "stage": S::NAME,
        "about": S::ABOUT,
        "hidden": S::HIDDEN,
        "output_kind": S::OUTPUT_KIND,
        "output_schema": S::OUTPUT_SCHEMA,
        "outputs": S::OUTPUTS,
        "version": env!("CARGO_PKG_VERSION"),
        "tools": S::tools(),
        "inputs": inputs,
        "param_docs": param_docs::<S>(&params),
        "params": params,
    }))
}

/// Builds a spec from hand-run flags.
fn spec_from_flags<S: Stage>(m: &ArgMatches) -> anyhow::Result<(StageSpec, PathBuf)> {
    let out: PathBuf = m
        .get_one::<String>("out")
        .ok_or_else(|| anyhow!("--out DIR is required (or --spec SPEC.json)"))?
        .into();
    let mut inputs = BTreeMap::new();
    for input in S::INPUTS {
        if let Some(vals) = m.get_many::<String>(input.name) {
            let paths: Vec<PathBuf> = vals.map(PathBuf::from).collect();
            let r = if paths.len() == 1 {
                InputRef::One(paths[0].clone())
            } else {
                InputRef::Many(paths)
            };
            inputs.insert(input.name.to_owned(), r);
        } else if input.required {
            bail!("--{} DIR is required: {}", input.name, input.help);
        }
    }
    let params = S::Params::from_arg_matches(m)?;
    S::validate(&params)?;
    let params = serde_json::to_value(params)?;
    check_hand_out::<S>(&out, &inputs, &params, m.get_flag("force"))?;
    let staging = staging_dir(&out)?;
    let work_dir = m
        .get_one::<String>("work-dir")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(format!("{}.work", out.display())));
    let spec = StageSpec {
        stage: S::NAME.to_owned(),
        run: S::NAME.to_owned(),
        inputs,
        input_hashes: BTreeMap::new(),
        params,
        item: None,
        out_dir: staging,
        work_dir,
        events: None,
        cache_key: None,
        threads: None,
        device: None,
        run_record: None,
    };
    Ok((spec, out))
}

/// Refuses a hand-run `--out` whose replacement could lose data the tool did
/// not make: one that is, contains or lies inside an input (always), or a
/// non-empty path that is not an earlier output of this stage (unless
/// `force`).
fn check_hand_out<S: Stage>(
    out: &Path,
    inputs: &BTreeMap<String, InputRef>,
    params: &Value,
    force: bool,
) -> anyhow::Result<()> {
    let out_abs = absolute_path(out)?;
    let mut guarded: Vec<(String, PathBuf)> = Vec::new();
    for (name, r) in inputs {
        let paths = match r {
            InputRef::One(p) => std::slice::from_ref(p),
            InputRef::Many(v) => v.as_slice(),
        };
        guarded.extend(paths.iter().map(|p| (format!("--{name}"), p.clone())));
    }
    // Path-valued params (masks, prior folders, weights) are inputs too; any
    // string param naming an existing path is guarded, so a new param
    // cannot forget to declare itself.
    if let Value::Object(map) = params {
        for (k, v) in map {
            if let Some(s) = v.as_str().filter(|s| !s.is_empty())
                && Path::new(s).exists()
            {
                guarded.push((format!("--{}", k.replace('_', "-")), PathBuf::from(s)));
            }
        }
    }
    for (flag, p) in &guarded {
        let p_abs = absolute_path(p)?;
        let clash = if out_abs == p_abs {
            Some("is")
        } else if out_abs.starts_with(&p_abs) {
            Some("lies inside")
        } else if p_abs.starts_with(&out_abs) {
            Some("contains")
        } else {
            None
        };
        if let Some(how) = clash {
            bail!(
                "--out {} {how} the input {flag} {}: writing there would destroy it; choose another --out",
                out.display(),
                p.display()
            );
        }
    }
    if force {
        return Ok(());
    }
    let meta = match std::fs::symlink_metadata(out) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(e).with_context(|| format!("--out {}", out.display())),
    };
    if !meta.is_dir() {
        bail!(
            "--out {} exists and is not a directory; remove it or pass --force to replace it",
            out.display()
        );
    }
    let empty = std::fs::read_dir(out)
        .with_context(|| format!("reading --out {}", out.display()))?
        .next()
        .is_none();
    if empty {
        return Ok(());
    }
    let exe = format!("urbangs-{}", S::NAME);
    match Manifest::read(out) {
        Ok(m) if m.producer.executable == exe => Ok(()),
        Ok(m) => bail!(
            "--out {} holds an artifact of {}, not of {exe}; choose another --out or pass --force to replace it",
            out.display(),
            m.producer.executable
        ),
        Err(_) => bail!(
            "--out {} is not empty and has no {MANIFEST_FILE} of {exe}, so it is not an earlier output of this stage; \
             choose another --out or pass --force to replace it (its contents would be deleted)",
            out.display()
        ),
    }
}

/// `p` made absolute and resolved through symlinks as far as it exists, so
/// two spellings of one place compare equal.
fn absolute_path(p: &Path) -> anyhow::Result<PathBuf> {
    let abs = std::path::absolute(p).with_context(|| format!("resolving {}", p.display()))?;
    let mut existing = abs.as_path();
    let mut rest = Vec::new();
    loop {
        if let Ok(c) = existing.canonicalize() {
            let mut out = c;
            out.extend(rest.iter().rev());
            return Ok(out);
        }
        match (existing.parent(), existing.file_name()) {
            (Some(parent), Some(name)) => {
                rest.push(name.to_owned());
                existing = parent;
            }
            _ => return Ok(abs),
        }
    }
}

/// Re-hashes every input artifact against its manifest before the stage
/// reads it: a published file changed after the fact (a flipped byte, a
/// hand edit) is an error that names the file and the producing stage, never
/// a silently different result. Inputs without a manifest (a dataset folder)
/// are not artifacts and are read as they are.
fn verify_inputs(spec: &StageSpec, events: &EventSink) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    let (mut files, mut bytes) = (0usize, 0u64);
    for (name, r) in &spec.inputs {
        let paths = match r {
            InputRef::One(p) => std::slice::from_ref(p),
            InputRef::Many(v) => v.as_slice(),
        };
        for dir in paths {
            if !dir.join(MANIFEST_FILE).is_file() {
                continue;
            }
            let m = Manifest::read(dir)?;
            m.verify(dir).map_err(|e| {
                anyhow!(
                    "input '{name}': {e}; rerun the stage that produced it \
                     (`urbangs run --force {}`, or rerun `urbangs {}` by hand)",
                    m.producer.stage,
                    m.producer.executable.trim_start_matches("urbangs-")
                )
            })?;
            files += m.files.len();
            bytes += m.files.iter().map(|f| f.size).sum::<u64>();
        }
    }
    if files > 0 {
        events.info(format!(
            "inputs verified: {files} files, {:.1} MiB in {:.2} s",
            bytes as f64 / (1024.0 * 1024.0),
            started.elapsed().as_secs_f64()
        ));
    }
    Ok(())
}

/// A fresh temporary directory next to `out`, so the final rename stays on
/// one filesystem.
fn staging_dir(out: &Path) -> anyhow::Result<PathBuf> {
    let parent = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let name = out
        .file_name()
        .ok_or_else(|| anyhow!("--out {} has no directory name", out.display()))?
        .to_string_lossy();
    let staging = parent.join(format!(".{name}.partial-{}", std::process::id()));
    if staging.exists() {
        std::fs::remove_dir_all(&staging)?;
    }
    Ok(staging)
}

/// `--check-params`: the parameters resolve over the defaults and pass the
/// stage's [`Stage::validate`].
fn check_params<S: Stage>(json: &str) -> anyhow::Result<()> {
    let given: Value = serde_json::from_str(json).context("--check-params takes a JSON object")?;
    S::validate(&resolve_params::<S>(&given)?)
}

fn run_spec<S: Stage>(spec: StageSpec) -> anyhow::Result<()> {
    let params = resolve_params::<S>(&spec.params)?;
    S::validate(&params)?;
    std::fs::create_dir_all(&spec.out_dir)
        .with_context(|| format!("creating {}", spec.out_dir.display()))?;
    std::fs::create_dir_all(&spec.work_dir)
        .with_context(|| format!("creating {}", spec.work_dir.display()))?;
    let events = EventSink::open(spec.events.as_deref())
        .with_context(|| "opening the events file".to_string())?;
    verify_inputs(&spec, &events)?;
    let resolved = serde_json::to_value(&params)?;
    let mut ctx = StageContext {
        spec,
        events,
        lists: BTreeMap::new(),
        volatile: Vec::new(),
    };
    S::run(&mut ctx, &params)?;
    let missing: Vec<&str> = S::OUTPUTS
        .iter()
        .copied()
        .filter(|f| !ctx.spec.out_dir.join(f).exists())
        .collect();
    if !missing.is_empty() {
        bail!(
            "finished without writing its declared output(s) {} in {}",
            missing.join(", "),
            ctx.spec.out_dir.display()
        );
    }
    let mut writer = ArtifactWriter::new(&ctx.spec.out_dir, S::OUTPUT_KIND, S::OUTPUT_SCHEMA);
    writer.lists = std::mem::take(&mut ctx.lists);
    writer.volatile = std::mem::take(&mut ctx.volatile);
    writer.finish(
        Producer {
            stage: ctx.spec.stage.clone(),
            executable: format!("urbangs-{}", S::NAME),
            version: env!("CARGO_PKG_VERSION").to_owned(),
        },
        ctx.spec.cache_key.clone(),
        ctx.spec.input_hashes.clone(),
        resolved,
    )?;
    Ok(())
}

/// Entry point of every stage binary: `fn main() -> ExitCode { stage_main::<MyStage>() }`.
///
/// Exit codes: 0 success, 1 the stage failed (the message says why), 2 bad
/// command line or parameters.
pub fn stage_main<S: Stage>() -> ExitCode {
    let m = match command::<S>().try_get_matches() {
        Ok(m) => m,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() {
                ExitCode::from(2)
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    if m.get_flag("describe") {
        return match describe::<S>() {
            Ok(v) => {
                // A reader that stops early (`| head`) is not an error.
                use std::io::Write as _;
                let text = serde_json::to_string_pretty(&v).expect("json");
                let _ = writeln!(std::io::stdout(), "{text}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::from(2)
            }
        };
    }
    if let Some(json) = m.get_one::<String>("check-params") {
        return match check_params::<S>(json) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("{e:#}");
                ExitCode::from(2)
            }
        };
    }
    let result = if let Some(spec_path) = m.get_one::<String>("spec") {
        StageSpec::read(Path::new(spec_path))
            .map_err(|e| anyhow!(e))
            .and_then(run_spec::<S>)
    } else {
        match spec_from_flags::<S>(&m) {
            Ok((spec, out)) => {
                let staging = spec.out_dir.clone();
                let r = run_spec::<S>(spec).and_then(|()| publish(&staging, &out));
                if r.is_err() {
                    let _ = std::fs::remove_dir_all(&staging);
                }
                r
            }
            Err(e) => {
                eprintln!("error: {e:#}");
                return ExitCode::from(2);
            }
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: urbangs-{}: {e:#}", S::NAME);
            ExitCode::from(1)
        }
    }
}

/// Moves a finished staging directory into place, replacing what
/// [`check_hand_out`] allowed to be replaced (an empty directory, an earlier
/// output of the stage, or anything under `--force`).
fn publish(staging: &Path, out: &Path) -> anyhow::Result<()> {
    match std::fs::symlink_metadata(out) {
        Ok(m) if m.is_dir() => std::fs::remove_dir_all(out)
            .with_context(|| format!("replacing the old {}", out.display()))?,
        Ok(_) => std::fs::remove_file(out)
            .with_context(|| format!("replacing the old {}", out.display()))?,
        Err(_) => {}
    }
    std::fs::rename(staging, out)
        .with_context(|| format!("publishing {} to {}", staging.display(), out.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(clap::Args, Serialize, serde::Deserialize, Clone)]
    struct P {
        #[arg(long, default_value_t = false)]
        write: bool,
    }

    struct Declares;

    impl Stage for Declares {
        const NAME: &'static str = "declares";
        const ABOUT: &'static str = "declares model.ply";
        const INPUTS: &'static [InputDecl] = &[];
        const OUTPUT_KIND: &'static str = "model";
        const OUTPUT_SCHEMA: u32 = 1;
        const OUTPUTS: &'static [&'static str] = &["model.ply"];
        type Params = P;

        fn run(ctx: &mut StageContext, p: &P) -> anyhow::Result<()> {
            if p.write {
                std::fs::write(ctx.out_dir().join("model.ply"), b"ply")?;
            }
            Ok(())
        }
    }

    fn spec(dir: &Path, write: bool) -> StageSpec {
        StageSpec {
            stage: "s".into(),
            run: "declares".into(),
            inputs: BTreeMap::new(),
            input_hashes: BTreeMap::new(),
            params: serde_json::json!({ "write": write }),
            item: None,
            out_dir: dir.join("out"),
            work_dir: dir.join("work"),
            events: None,
            cache_key: Some("k".into()),
            threads: None,
            device: Some(1),
            run_record: None,
        }
    }

    #[test]
    fn declared_outputs_are_required_and_described() {
        let d = tempfile::tempdir().unwrap();
        let e = run_spec::<Declares>(spec(d.path(), false))
            .unwrap_err()
            .to_string();
        assert!(e.contains("declared output(s) model.ply"), "{e}");
        assert!(!d.path().join("out/manifest.json").exists());

        let d = tempfile::tempdir().unwrap();
        run_spec::<Declares>(spec(d.path(), true)).unwrap();
        let m = urbangs_artifacts::manifest::Manifest::read_expecting(
            &d.path().join("out"),
            "model",
            1,
        )
        .unwrap();
        assert_eq!(m.cache_key.as_deref(), Some("k"));
        assert_eq!(m.files.len(), 1);

        let v = describe::<Declares>().unwrap();
        assert_eq!(v["outputs"], serde_json::json!(["model.ply"]));
        assert_eq!(v["params"], serde_json::json!({ "write": false }));
        assert_eq!(v["version"], env!("CARGO_PKG_VERSION"));
        assert_eq!(v["tools"], serde_json::json!({}));
    }
}
