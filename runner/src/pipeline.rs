//! `pipeline.yaml`: parsing, `--set` overrides, `${...}` references to the
//! global `params` and `dataset` sections, and the structural checks
//! (unknown stage, missing input reference, bad `foreach`, cycles).
//!
//! Format (the reference is docs/pipeline.md):
//! ```yaml
//! params:                 # global sections, referenced as ${engine.backend}
//!   engine: {backend: cpu}
//! dataset:                # where `$dataset` inputs come from
//!   from: synth           # the stage that generates it when `path` is null
//!   path: null            # a real dataset directory (hashed by content)
//!   kind: mill19
//!   convert:              # kinds a stage turns into another first
//!     images: {stage: sfm, kind: colmap}
//! stages:
//!   import:
//!     run: colmap-import  # executable urbangs-colmap-import
//!     inputs: {dataset: $dataset}
//!     params: {kind: "${dataset.kind}"}
//!   refine:
//!     run: train
//!     foreach: partition.blocks
//!     resources: {threads: 2, gpus: 1, mem: 8G}
//!     slurm: {partition: gpu, time: "2:00:00", account: proj, extra_args: [--qos=high]}
//! ```
//! Parsing goes through typed serde structs so `yaml_serde` reports line and
//! column for malformed YAML and misspelt fields alike.
//!
//! `dataset.convert` makes a folder that no stage reads directly (a folder
//! of photos) a dataset: while `path` is set and `kind` is a key of
//! `convert`, the converting stage reads `path` as its `$dataset`, every
//! other `$dataset` input is that stage's artifact, and `${dataset.kind}`
//! is the kind it writes. Otherwise the converting stage is skipped, like
//! `from` while `path` is set: its `$dataset` input and the inputs that
//! name it are left unwired (so a stage can take its artifact as an
//! optional input).

use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::{Path, PathBuf};

use anyhow::{Context, anyhow, bail};
use petgraph::graph::{DiGraph, NodeIndex};
use serde::de::{MapAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize};
use serde_json::{Map, Value};

/// The input reference meaning "the pipeline's dataset".
pub const DATASET_REF: &str = "$dataset";

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PipelineFile {
    #[serde(default)]
    params: Map<String, Value>,
    #[serde(default)]
    dataset: DatasetSection,
    stages: OrderedStages,
}

/// The top-level `dataset` section.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetSection {
    /// Stage that generates the dataset when `path` is null (`synth`).
    #[serde(default)]
    pub from: Option<String>,
    /// A dataset directory on disk; when set, `from` is not run.
    #[serde(default)]
    pub path: Option<PathBuf>,
    /// Dataset layout, for stages to reference as `${dataset.kind}`.
    #[serde(default)]
    pub kind: Option<String>,
    /// Kinds a stage converts before the others read the dataset.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub convert: BTreeMap<String, Conversion>,
}

/// One entry of `dataset.convert`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Conversion {
    /// The stage that reads `dataset.path`.
    pub stage: String,
    /// The layout of its artifact: what `${dataset.kind}` means meanwhile.
    pub kind: String,
}

impl DatasetSection {
    /// The conversion in force: `path` is set and `kind` is converted.
    pub fn active_conversion(&self) -> Option<&Conversion> {
        self.path.as_ref()?;
        self.convert.get(self.kind.as_deref()?)
    }

    /// The kinds stage `id` converts.
    fn kinds_converted_by(&self, id: &str) -> Vec<&str> {
        self.convert
            .iter()
            .filter(|(_, c)| c.stage == id)
            .map(|(k, _)| k.as_str())
            .collect()
    }
}

/// One entry of `stages:` as written.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageDef {
    /// Executable suffix: `run: train` runs `urbangs-train`.
    pub run: String,
    /// Input name → stage id (or `$dataset`).
    #[serde(default)]
    pub inputs: BTreeMap<String, String>,
    #[serde(default)]
    pub params: Map<String, Value>,
    /// `<stage>.<list>`: one job per element of that stage's manifest list.
    #[serde(default)]
    pub foreach: Option<String>,
    #[serde(default)]
    pub resources: Resources,
    /// Used only by `--executor slurm`.
    #[serde(default)]
    pub slurm: SlurmOpts,
}

/// A stage's `slurm:` section: what `sbatch` is asked for. Unset fields fall
/// back to `resources` (`cpus` ← threads, `mem` ← mem, `gpus` ← gpus) or to
/// the cluster's defaults.
#[derive(Clone, Debug, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SlurmOpts {
    #[serde(default)]
    pub partition: Option<String>,
    /// Wall-time limit as sbatch takes it (`2:00:00`, `30`).
    #[serde(default)]
    pub time: Option<String>,
    /// Memory as sbatch takes it (`8G`).
    #[serde(default)]
    pub mem: Option<String>,
    #[serde(default)]
    pub cpus: Option<usize>,
    /// A `--gres` string (`gpu:a100:1`); takes precedence over `gpus`.
    #[serde(default)]
    pub gres: Option<String>,
    #[serde(default)]
    pub gpus: Option<usize>,
    #[serde(default)]
    pub account: Option<String>,
    /// Passed to sbatch verbatim, one argument each (`[--qos=high]`).
    #[serde(default)]
    pub extra_args: Vec<String>,
}

/// What a job needs from the executor.
#[derive(Clone, Debug, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Resources {
    /// CPU threads (passed to the stage as its thread budget).
    #[serde(default)]
    pub threads: Option<usize>,
    /// GPU slots; the first slot index is passed as `spec.device`.
    #[serde(default)]
    pub gpus: usize,
    /// Memory, bytes or with a K/M/G/T suffix (`8G`).
    #[serde(default, deserialize_with = "de_mem")]
    pub mem: Option<u64>,
}

fn de_mem<'de, D: Deserializer<'de>>(d: D) -> Result<Option<u64>, D::Error> {
    let v = Option::<Value>::deserialize(d)?;
    match v {
        None | Some(Value::Null) => Ok(None),
        Some(Value::Number(n)) => n
            .as_u64()
            .map(Some)
            .ok_or_else(|| serde::de::Error::custom("mem must be a non-negative number of bytes")),
        Some(Value::String(s)) => parse_mem(&s).map(Some).map_err(serde::de::Error::custom),
        Some(other) => Err(serde::de::Error::custom(format!(
            "mem must be bytes or a size like 8G, found {other}"
        ))),
    }
}

/// `512M`, `8G`, `1.5G`, `1024` (bytes); suffixes are binary (G = 2^30).
pub fn parse_mem(s: &str) -> Result<u64, String> {
    let t = s.trim();
    let (num, mult) = match t.char_indices().last() {
        Some((i, c)) if c.is_ascii_alphabetic() => {
            let m: u64 = match c.to_ascii_uppercase() {
                'K' => 1 << 10,
                'M' => 1 << 20,
                'G' => 1 << 30,
                'T' => 1 << 40,
                'B' => 1,
                _ => return Err(format!("mem '{s}': unknown unit '{c}' (use K, M, G or T)")),
            };
            (&t[..i], m)
        }
        _ => (t, 1),
    };
    let x: f64 = num
        .trim()
        .parse()
        .map_err(|_| format!("mem '{s}' is not a size like 512M or 8G"))?;
    if !x.is_finite() || x < 0.0 {
        return Err(format!("mem '{s}' must be a non-negative size"));
    }
    Ok((x * mult as f64).round() as u64)
}

/// `stages:` keeps the file's order (for `dag` and tie-breaking) and rejects
/// a stage id defined twice.
#[derive(Debug)]
struct OrderedStages(Vec<(String, StageDef)>);

impl<'de> Deserialize<'de> for OrderedStages {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = OrderedStages;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a mapping from stage id to stage definition")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<OrderedStages, A::Error> {
                let mut out: Vec<(String, StageDef)> = Vec::new();
                while let Some(id) = map.next_key::<String>()? {
                    if out.iter().any(|(k, _)| *k == id) {
                        return Err(serde::de::Error::custom(format!(
                            "stage '{id}' is defined twice"
                        )));
                    }
                    let def = map.next_value::<StageDef>()?;
                    out.push((id, def));
                }
                Ok(OrderedStages(out))
            }
        }
        d.deserialize_map(V)
    }
}

/// Where an input comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum Source {
    Stage(usize),
    /// `dataset.path`: a directory outside the workspace.
    External(PathBuf),
}

#[derive(Clone, Debug)]
pub struct StageNode {
    pub id: String,
    pub def: StageDef,
    /// Params after `${...}` substitution (not yet merged with defaults).
    pub params: Map<String, Value>,
    /// Input name → source.
    pub inputs: BTreeMap<String, Source>,
    /// `(source stage, list name)`.
    pub foreach: Option<(usize, String)>,
}

impl StageNode {
    pub fn executable_name(&self) -> String {
        format!("urbangs-{}", self.def.run)
    }

    /// Stages this one waits for (inputs and the fan-out source).
    pub fn deps(&self) -> Vec<usize> {
        let mut d: Vec<usize> = self
            .inputs
            .values()
            .filter_map(|s| match s {
                Source::Stage(i) => Some(*i),
                Source::External(_) => None,
            })
            .chain(self.foreach.as_ref().map(|(s, _)| *s))
            .collect();
        d.sort_unstable();
        d.dedup();
        d
    }
}

#[derive(Clone, Debug)]
pub struct Pipeline {
    pub path: PathBuf,
    pub globals: Map<String, Value>,
    pub dataset: DatasetSection,
    pub stages: Vec<StageNode>,
    /// Topological order (ties broken by file order).
    pub order: Vec<usize>,
}

/// One `--set key=value`, value parsed as YAML.
#[derive(Clone, Debug, PartialEq)]
pub struct Override {
    pub path: Vec<String>,
    pub value: Value,
}

impl Override {
    pub fn parse(s: &str) -> anyhow::Result<Override> {
        let (k, v) = s
            .split_once('=')
            .ok_or_else(|| anyhow!("--set '{s}': expected KEY=VALUE, e.g. synth.preset=tiny"))?;
        let path: Vec<String> = k.trim().split('.').map(str::to_owned).collect();
        if path.len() < 2 || path.iter().any(String::is_empty) {
            bail!("--set '{s}': the key must be SECTION.NAME (e.g. train.lambda_dn=0)");
        }
        let yaml: yaml_serde::Value = yaml_serde::from_str(v)
            .map_err(|e| anyhow!("--set '{s}': the value is not valid YAML: {e}"))?;
        if let Some(at) = non_finite(&yaml, k.trim()) {
            bail!("--set '{s}': {at} is not a finite number; parameters must be finite");
        }
        let value = serde_json::to_value(yaml)
            .map_err(|e| anyhow!("--set '{s}': the value cannot be used as a parameter: {e}"))?;
        Ok(Override { path, value })
    }
}

/// The dotted path (under `prefix`) of the first NaN or infinite number in
/// a YAML value, if any.
fn non_finite(v: &yaml_serde::Value, prefix: &str) -> Option<String> {
    let join = |k: &str| {
        if prefix.is_empty() {
            k.to_owned()
        } else {
            format!("{prefix}.{k}")
        }
    };
    match v {
        yaml_serde::Value::Number(n) if n.as_f64().is_some_and(|f| !f.is_finite()) => Some(
            format!("{} = {n}", if prefix.is_empty() { "value" } else { prefix }),
        ),
        yaml_serde::Value::Sequence(items) => items
            .iter()
            .enumerate()
            .find_map(|(i, x)| non_finite(x, &format!("{prefix}[{i}]"))),
        yaml_serde::Value::Mapping(m) => m.iter().find_map(|(k, x)| {
            let key = match k {
                yaml_serde::Value::String(s) => s.clone(),
                other => format!("{other:?}"),
            };
            non_finite(x, &join(&key))
        }),
        yaml_serde::Value::Tagged(t) => non_finite(&t.value, prefix),
        _ => None,
    }
}

impl Pipeline {
    pub fn load(path: &Path, overrides: &[Override]) -> anyhow::Result<Pipeline> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read pipeline {}", path.display()))?;
        Pipeline::parse(&text, path, overrides)
    }

    pub fn parse(text: &str, path: &Path, overrides: &[Override]) -> anyhow::Result<Pipeline> {
        let file = read_file(text, path)?;
        let mut globals = file.params;
        let mut dataset = file.dataset;
        let mut defs = file.stages.0;
        for o in overrides {
            apply_override(o, &mut defs, &mut globals, &mut dataset)?;
        }
        let r = Resolver {
            path,
            index: defs
                .iter()
                .enumerate()
                .map(|(i, (id, _))| (id.clone(), i))
                .collect(),
            known: defs
                .iter()
                .map(|(k, _)| k.as_str())
                .collect::<Vec<_>>()
                .join(", "),
            conversion: dataset.active_conversion().cloned(),
            dataset: &dataset,
        };
        r.check_dataset()?;
        let mut scope = globals.clone();
        let mut dataset_scope = serde_json::to_value(&dataset)?;
        if let Some(c) = &r.conversion {
            dataset_scope["kind"] = Value::String(c.kind.clone());
        }
        scope.insert("dataset".into(), dataset_scope);

        let mut stages = Vec::with_capacity(defs.len());
        for (id, def) in &defs {
            let mut params = Map::new();
            for (k, v) in &def.params {
                let v = substitute(v, &scope)
                    .map_err(|e| anyhow!("{}: stage '{id}' param '{k}': {e}", path.display()))?;
                params.insert(k.clone(), v);
            }
            let mut inputs = BTreeMap::new();
            for (name, reference) in &def.inputs {
                if let Some(src) = r.input_source(id, name, reference)? {
                    inputs.insert(name.clone(), src);
                }
            }
            let foreach = match &def.foreach {
                None => None,
                Some(f) => Some(r.foreach(id, f)?),
            };
            stages.push(StageNode {
                id: id.clone(),
                def: def.clone(),
                params,
                inputs,
                foreach,
            });
        }
        for s in &stages {
            if let Some((src, _)) = &s.foreach
                && stages[*src].foreach.is_some()
            {
                bail!(
                    "{}: stage '{}' fans out over '{}', which is itself a fan-out stage; fan out over a single-job stage",
                    path.display(),
                    s.id,
                    stages[*src].id
                );
            }
        }
        drop(r);
        let order = topo_order(&stages).map_err(|cycle| {
            anyhow!(
                "{}: the stages form a cycle: {}",
                path.display(),
                cycle.join(" → ")
            )
        })?;
        Ok(Pipeline {
            path: path.to_owned(),
            globals,
            dataset,
            stages,
            order,
        })
    }

    pub fn stage_index(&self, id: &str) -> anyhow::Result<usize> {
        self.stages.iter().position(|s| s.id == id).ok_or_else(|| {
            anyhow!(
                "unknown stage '{id}' (stages: {})",
                self.stages
                    .iter()
                    .map(|s| s.id.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        })
    }

    /// Why `stage` is not run, if it is not: it generates the dataset and
    /// `dataset.path` is set, or it converts a kind the dataset is not
    /// (either only while no stage names it directly).
    pub fn skip_reason(&self, stage: usize) -> Option<String> {
        if self.stages.iter().any(|s| s.deps().contains(&stage)) {
            return None;
        }
        let id = &self.stages[stage].id;
        if self.dataset.path.is_some() && self.dataset.from.as_deref() == Some(id) {
            return Some("dataset.path is set".into());
        }
        let kinds = self.dataset.kinds_converted_by(id);
        let active = self
            .dataset
            .active_conversion()
            .is_some_and(|c| c.stage == *id);
        (!kinds.is_empty() && !active).then(|| {
            format!(
                "dataset.kind is not {} with a dataset.path",
                kinds.join(" or ")
            )
        })
    }

    pub fn is_skipped(&self, stage: usize) -> bool {
        self.skip_reason(stage).is_some()
    }

    /// Stages downstream of `stage`, including itself.
    pub fn descendants(&self, stage: usize) -> Vec<bool> {
        let mut mark = vec![false; self.stages.len()];
        mark[stage] = true;
        for &i in &self.order {
            if self.stages[i].deps().iter().any(|&d| mark[d]) {
                mark[i] = true;
            }
        }
        mark
    }

    /// The stages a run must consider: everything (minus a skipped dataset
    /// generator), or `until` and its ancestors.
    pub fn needed(&self, until: Option<usize>) -> Vec<bool> {
        let mut mark = vec![false; self.stages.len()];
        match until {
            Some(u) => mark[u] = true,
            None => {
                for (i, m) in mark.iter_mut().enumerate() {
                    *m = !self.is_skipped(i);
                }
            }
        }
        for &i in self.order.iter().rev() {
            if mark[i] {
                for d in self.stages[i].deps() {
                    mark[d] = true;
                }
            }
        }
        mark
    }
}

fn absolute(pipeline: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        return p.to_owned();
    }
    // Relative dataset paths are relative to the current directory, like
    // every other path on the command line.
    std::env::current_dir()
        .map(|d| d.join(p))
        .unwrap_or_else(|_| pipeline.parent().unwrap_or(Path::new(".")).join(p))
}

fn apply_override(
    o: &Override,
    defs: &mut [(String, StageDef)],
    globals: &mut Map<String, Value>,
    dataset: &mut DatasetSection,
) -> anyhow::Result<()> {
    let key = o.path.join(".");
    let head = o.path[0].as_str();
    if let Some((_, def)) = defs.iter_mut().find(|(id, _)| id == head) {
        set_path(&mut def.params, &o.path[1..], o.value.clone());
        return Ok(());
    }
    if head == "dataset" {
        let mut v = serde_json::to_value(&*dataset)?;
        let Value::Object(m) = &mut v else {
            unreachable!("the dataset section serialises to a mapping")
        };
        set_path(m, &o.path[1..], o.value.clone());
        *dataset = serde_json::from_value(v).map_err(|e| {
            anyhow!("--set {key}: {e} (the dataset section has from, path, kind, convert)")
        })?;
        return Ok(());
    }
    if globals.contains_key(head) {
        set_path(globals, &o.path, o.value.clone());
        return Ok(());
    }
    let stages: Vec<_> = defs.iter().map(|(k, _)| k.as_str()).collect();
    let sections: Vec<_> = globals.keys().map(String::as_str).collect();
    bail!(
        "--set {key}: '{head}' is neither a stage ({}), nor `dataset`, nor a global params section ({})",
        stages.join(", "),
        if sections.is_empty() {
            "none defined".to_string()
        } else {
            sections.join(", ")
        }
    )
}

fn set_path(map: &mut Map<String, Value>, path: &[String], value: Value) {
    let (last, parents) = path.split_last().expect("override paths are non-empty");
    let mut cur = map;
    for p in parents {
        let entry = cur
            .entry(p.clone())
            .or_insert_with(|| Value::Object(Map::new()));
        if !entry.is_object() {
            *entry = Value::Object(Map::new());
        }
        cur = entry.as_object_mut().expect("just made an object");
    }
    cur.insert(last.clone(), value);
}

/// Replaces `${a.b}` references. A string that is exactly one reference
/// takes the referenced value with its type; a reference inside a longer
/// string is interpolated (scalars only).
fn substitute(v: &Value, scope: &Map<String, Value>) -> Result<Value, String> {
    match v {
        Value::String(s) => substitute_str(s, scope),
        Value::Array(a) => a
            .iter()
            .map(|x| substitute(x, scope))
            .collect::<Result<_, _>>()
            .map(Value::Array),
        Value::Object(m) => m
            .iter()
            .map(|(k, x)| Ok((k.clone(), substitute(x, scope)?)))
            .collect::<Result<_, String>>()
            .map(Value::Object),
        other => Ok(other.clone()),
    }
}

fn lookup<'a>(scope: &'a Map<String, Value>, reference: &str) -> Result<&'a Value, String> {
    let mut parts = reference.split('.');
    let first = parts.next().unwrap_or_default();
    let mut cur = scope.get(first);
    for p in parts {
        cur = cur.and_then(|c| c.get(p));
    }
    cur.ok_or_else(|| {
        format!(
            "${{{reference}}} is not defined (global sections: {}; and dataset.*)",
            scope
                .keys()
                .filter(|k| *k != "dataset")
                .cloned()
                .collect::<Vec<_>>()
                .join(", ")
        )
    })
}

fn substitute_str(s: &str, scope: &Map<String, Value>) -> Result<Value, String> {
    if let Some(inner) = s.strip_prefix("${").and_then(|r| r.strip_suffix('}'))
        && !inner.contains(['{', '}', '$'])
    {
        return lookup(scope, inner).cloned();
    }
    if !s.contains("${") {
        return Ok(Value::String(s.to_owned()));
    }
    let mut out = String::new();
    let mut rest = s;
    while let Some(start) = rest.find("${") {
        out.push_str(&rest[..start]);
        let after = &rest[start + 2..];
        let end = after
            .find('}')
            .ok_or_else(|| format!("unterminated reference in '{s}'"))?;
        match lookup(scope, &after[..end])? {
            Value::String(x) => out.push_str(x),
            Value::Number(n) => out.push_str(&n.to_string()),
            Value::Bool(b) => out.push_str(&b.to_string()),
            other => {
                return Err(format!(
                    "${{{}}} is {other}, which cannot be placed inside the string '{s}'",
                    &after[..end]
                ));
            }
        }
        rest = &after[end + 1..];
    }
    out.push_str(rest);
    Ok(Value::String(out))
}

/// Kahn's algorithm over file order; on a cycle, names one.
/// The pipeline file, with the checks that need the raw YAML (non-finite
/// numbers) or come before any reference is resolved (stage ids).
fn read_file(text: &str, path: &Path) -> anyhow::Result<PipelineFile> {
    let file: PipelineFile = yaml_serde::from_str(text).map_err(|e| {
        // yaml_serde's message already carries "at line L column C".
        anyhow!("{}: {e}", path.display())
    })?;
    // JSON has no NaN or infinity: serde would turn `.nan` into null and
    // the stage would later complain about a null, so say it here.
    if let Ok(doc) = yaml_serde::from_str::<yaml_serde::Value>(text)
        && let Some(at) = non_finite(&doc, "")
    {
        bail!(
            "{}: {at} is not a finite number; parameters must be finite",
            path.display()
        );
    }
    if file.stages.0.is_empty() {
        bail!("{}: `stages:` is empty", path.display());
    }
    for (id, _) in &file.stages.0 {
        if id.is_empty() || id.starts_with('$') || id.contains(['.', '/', '[', ']']) {
            bail!(
                "{}: stage id '{id}' must not be empty, start with '$' or contain '.', '/', '[' or ']'",
                path.display()
            );
        }
    }
    Ok(file)
}

/// Resolves the references of a pipeline's stages (inputs, `$dataset`,
/// `foreach`) to stage indices and external paths.
struct Resolver<'a> {
    path: &'a Path,
    index: HashMap<String, usize>,
    /// The stage ids, for error messages.
    known: String,
    dataset: &'a DatasetSection,
    /// The conversion stage in force for this dataset kind, if any.
    conversion: Option<Conversion>,
}

impl Resolver<'_> {
    /// Conversions name defined stages, and a converted kind has a path.
    fn check_dataset(&self) -> anyhow::Result<()> {
        let (path, known, dataset) = (self.path.display(), &self.known, self.dataset);
        for (kind, c) in &dataset.convert {
            if !self.index.contains_key(&c.stage) {
                bail!(
                    "{path}: dataset.convert.{kind} names stage '{}', which is not defined (stages: {known})",
                    c.stage
                );
            }
        }
        if let (None, Some(kind)) = (&dataset.path, &dataset.kind)
            && let Some(c) = dataset.convert.get(kind)
        {
            bail!(
                "{path}: dataset.kind '{kind}' is converted by stage '{}' from dataset.path, which is not set (--set dataset.path=DIR)",
                c.stage
            );
        }
        if let Some(from) = &dataset.from
            && !self.index.contains_key(from)
        {
            bail!(
                "{path}: dataset.from names stage '{from}', which is not defined (stages: {known})"
            );
        }
        Ok(())
    }

    /// Whether `stage` converts some dataset kind but not this one: it
    /// reads nothing and is read by nobody.
    fn inactive(&self, stage: &str) -> bool {
        !self.dataset.kinds_converted_by(stage).is_empty()
            && self.conversion.as_ref().is_none_or(|c| c.stage != stage)
    }

    /// Where input `name` of stage `id` comes from (`None`: dropped, an
    /// inactive converter is involved).
    fn input_source(&self, id: &str, name: &str, r: &str) -> anyhow::Result<Option<Source>> {
        let (path, known) = (self.path.display(), &self.known);
        if self.inactive(r) || (r == DATASET_REF && self.inactive(id)) {
            return Ok(None);
        }
        if r != DATASET_REF {
            let Some(&i) = self.index.get(r) else {
                bail!(
                    "{path}: stage '{id}' input '{name}' refers to stage '{r}', which is not defined (stages: {known}; or $dataset)"
                );
            };
            return Ok(Some(Source::Stage(i)));
        }
        Ok(Some(match (&self.dataset.path, &self.dataset.from) {
            (Some(_), _) if self.conversion.as_ref().is_some_and(|c| c.stage != id) => {
                let c = self.conversion.as_ref().expect("checked");
                Source::Stage(self.index[&c.stage])
            }
            (Some(p), _) => Source::External(absolute(self.path, p)),
            // `check_dataset` made sure the stage exists.
            (None, Some(from)) => Source::Stage(self.index[from]),
            (None, None) => bail!(
                "{path}: stage '{id}' input '{name}' is $dataset, but the dataset section sets neither `path` nor `from`"
            ),
        }))
    }

    /// The stage and list a `foreach: STAGE.LIST` fans out over.
    fn foreach(&self, id: &str, f: &str) -> anyhow::Result<(usize, String)> {
        let (path, known) = (self.path.display(), &self.known);
        let Some((s, list)) = f.split_once('.') else {
            bail!("{path}: stage '{id}': foreach '{f}' must be STAGE.LIST (e.g. partition.blocks)");
        };
        let Some(&src) = self.index.get(s) else {
            bail!(
                "{path}: stage '{id}': foreach refers to stage '{s}', which is not defined (stages: {known})"
            );
        };
        Ok((src, list.to_owned()))
    }
}

fn topo_order(stages: &[StageNode]) -> Result<Vec<usize>, Vec<String>> {
    let mut g: DiGraph<usize, ()> = DiGraph::new();
    let nodes: Vec<NodeIndex> = (0..stages.len()).map(|i| g.add_node(i)).collect();
    for (i, s) in stages.iter().enumerate() {
        for d in s.deps() {
            g.add_edge(nodes[d], nodes[i], ());
        }
    }
    let mut indeg: Vec<usize> = stages.iter().map(|s| s.deps().len()).collect();
    let mut done = vec![false; stages.len()];
    let mut order = Vec::with_capacity(stages.len());
    while order.len() < stages.len() {
        let Some(next) = (0..stages.len()).find(|&i| !done[i] && indeg[i] == 0) else {
            return Err(name_cycle(&g, stages));
        };
        done[next] = true;
        order.push(next);
        for n in g.neighbors(nodes[next]) {
            indeg[g[n]] -= 1;
        }
    }
    Ok(order)
}

fn name_cycle(g: &DiGraph<usize, ()>, stages: &[StageNode]) -> Vec<String> {
    for scc in petgraph::algo::tarjan_scc(g) {
        let self_loop = scc.len() == 1 && g.contains_edge(scc[0], scc[0]);
        if scc.len() < 2 && !self_loop {
            continue;
        }
        // Walk inside the component until a node repeats: that is a cycle.
        let mut path = vec![scc[0]];
        loop {
            let cur = *path.last().expect("non-empty");
            let next = g
                .neighbors(cur)
                .find(|n| scc.contains(n))
                .expect("every node of a strongly connected component has a successor in it");
            if let Some(pos) = path.iter().position(|&p| p == next) {
                // Start at the stage defined first, so the message is stable.
                let mut cycle: Vec<usize> = path[pos..].iter().map(|&n| g[n]).collect();
                let first = (0..cycle.len())
                    .min_by_key(|&i| cycle[i])
                    .expect("non-empty");
                cycle.rotate_left(first);
                cycle.push(cycle[0]);
                return cycle.iter().map(|&i| stages[i].id.clone()).collect();
            }
            path.push(next);
        }
    }
    vec!["(unknown)".into()]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> anyhow::Result<Pipeline> {
        Pipeline::parse(text, Path::new("p.yaml"), &[])
    }

    #[test]
    fn mem_sizes() {
        assert_eq!(parse_mem("8G").unwrap(), 8 << 30);
        assert_eq!(parse_mem("1.5k").unwrap(), 1536);
        assert_eq!(parse_mem("100").unwrap(), 100);
        assert!(parse_mem("3X").is_err());
        assert!(parse_mem("lots").is_err());
    }

    #[test]
    fn references_and_overrides() {
        let text = "params: {engine: {backend: cpu, n: 3}}\n\
                    dataset: {from: a, kind: mill19}\n\
                    stages:\n  a: {run: t, params: {b: '${engine.backend}', n: '${engine.n}', s: 'x-${engine.n}-${dataset.kind}'}}\n  \
                    b: {run: t, inputs: {d: $dataset}}\n";
        let p = parse(text).unwrap();
        assert_eq!(p.stages[0].params["b"], "cpu");
        assert_eq!(p.stages[0].params["n"], 3);
        assert_eq!(p.stages[0].params["s"], "x-3-mill19");
        assert_eq!(p.stages[1].inputs["d"], Source::Stage(0));
        let o = [
            Override::parse("engine.backend=wgpu").unwrap(),
            Override::parse("dataset.path=/data").unwrap(),
            Override::parse("a.list=[2, 2]").unwrap(),
        ];
        let p = Pipeline::parse(text, Path::new("p.yaml"), &o).unwrap();
        assert_eq!(p.stages[0].params["b"], "wgpu");
        assert_eq!(p.stages[0].params["list"], serde_json::json!([2, 2]));
        assert_eq!(p.stages[1].inputs["d"], Source::External("/data".into()));
        assert!(p.is_skipped(0));
        assert_eq!(p.needed(None), vec![false, true]);
        let e = Pipeline::parse(
            text,
            Path::new("p.yaml"),
            &[Override::parse("zz.q=1").unwrap()],
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("'zz' is neither a stage (a, b)"), "{e}");
    }

    #[test]
    fn cycles_are_named() {
        let text = "stages:\n  a: {run: t, inputs: {x: c}}\n  b: {run: t, inputs: {x: a}}\n  c: {run: t, inputs: {x: b}}\n  d: {run: t}\n";
        let e = parse(text).unwrap_err().to_string();
        assert!(e.contains("cycle: a → b → c → a"), "{e}");
    }

    #[test]
    fn structural_errors() {
        let e = parse("stages:\n  a: {run: t, inputs: {x: nope}}\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("refers to stage 'nope', which is not defined"),
            "{e}"
        );
        let e = parse("stages:\n  a: {run: t}\n  a: {run: u}\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("defined twice"), "{e}");
        let e = parse("stages:\n  a: {run: t, inptus: {}}\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("unknown field `inptus`") && e.contains("line 2"),
            "{e}"
        );
        let e = parse("stages:\n  a: {run: t, params: {x: '${nope.y}'}}\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("${nope.y} is not defined"), "{e}");
    }

    #[test]
    fn a_converted_kind_runs_its_stage_first_and_is_skipped_otherwise() {
        let text = "dataset: {from: gen, path: null, kind: mill19, convert: {images: {stage: conv, kind: colmap}}}\n\
                    stages:\n  gen: {run: t}\n  \
                    conv: {run: t, inputs: {photos: $dataset}}\n  \
                    import: {run: t, inputs: {d: $dataset}, params: {kind: '${dataset.kind}'}}\n  \
                    report: {run: t, inputs: {s: conv, i: import}}\n";
        let set = |s: &[&str]| -> Vec<Override> {
            s.iter().map(|o| Override::parse(o).unwrap()).collect()
        };
        let load = |o: &[&str]| Pipeline::parse(text, Path::new("p.yaml"), &set(o));
        let (gen_, conv, import, report) = (0, 1, 2, 3);

        // The generated dataset: conv is skipped and report's `s` unwired.
        let p = load(&[]).unwrap();
        assert!(p.stages[conv].inputs.is_empty());
        assert_eq!(p.stages[import].inputs["d"], Source::Stage(gen_));
        assert_eq!(p.stages[import].params["kind"], "mill19");
        assert!(!p.stages[report].inputs.contains_key("s"));
        assert_eq!(
            p.skip_reason(conv).as_deref(),
            Some("dataset.kind is not images with a dataset.path")
        );
        assert_eq!(p.needed(None), vec![true, false, true, true]);

        // A COLMAP folder: the same, reading the folder.
        let p = load(&["dataset.path=/d", "dataset.kind=colmap"]).unwrap();
        assert_eq!(p.stages[import].inputs["d"], Source::External("/d".into()));
        assert!(p.is_skipped(conv) && p.is_skipped(gen_));
        assert!(!p.stages[report].inputs.contains_key("s"));

        // Photos: conv reads the folder, everyone else reads conv.
        let p = load(&["dataset.path=/photos", "dataset.kind=images"]).unwrap();
        assert_eq!(
            p.stages[conv].inputs["photos"],
            Source::External("/photos".into())
        );
        assert_eq!(p.stages[import].inputs["d"], Source::Stage(conv));
        assert_eq!(p.stages[import].params["kind"], "colmap");
        assert_eq!(p.stages[report].inputs["s"], Source::Stage(conv));
        assert_eq!(p.needed(None), vec![false, true, true, true]);
        assert_eq!(p.skip_reason(conv), None);

        let e = load(&["dataset.kind=images"]).unwrap_err().to_string();
        assert!(
            e.contains("dataset.kind 'images' is converted by stage 'conv' from dataset.path, which is not set"),
            "{e}"
        );
        let e = load(&["dataset.convert.images.stage=nope"])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("dataset.convert.images names stage 'nope'"),
            "{e}"
        );
    }
}
