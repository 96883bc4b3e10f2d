//! From a checked pipeline to jobs: resolves every stage's parameters
//! against its `--describe`, and expands a stage whose upstream outputs are
//! known into jobs (one, or one per fan-out item) with inputs wired and cache
//! keys computed. `run`, `status` and `--dry-run` share this.

use std::cell::OnceCell;
use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::bail;
use serde_json::Value;
use urbangs_artifacts::protocol::{FanoutItem, InputRef};

use crate::cache;
use crate::params;
use crate::pipeline::{Pipeline, Source};
use crate::stageinfo::{StageInfo, StageInfos};
use crate::workspace::Workspace;

/// A stage ready to plan: its executable (None while not built) and params.
#[derive(Clone, Debug)]
pub struct Prepared {
    pub info: Option<StageInfo>,
    pub params: Value,
}

/// One published artifact.
#[derive(Clone, Debug)]
pub struct Produced {
    pub dir: PathBuf,
    pub content_hash: String,
    pub lists: BTreeMap<String, Vec<Value>>,
}

/// What a finished stage offers downstream: one artifact, or (fan-out) one
/// per item in index order.
#[derive(Clone, Debug)]
pub struct StageOutput {
    pub fanned: bool,
    pub items: Vec<Produced>,
}

#[derive(Clone, Debug)]
pub struct JobPlan {
    pub stage: usize,
    pub item: Option<FanoutItem>,
    pub key: String,
    pub inputs: BTreeMap<String, InputRef>,
    pub input_hashes: BTreeMap<String, Vec<String>>,
    pub params: Value,
}

impl JobPlan {
    pub fn label(&self, p: &Pipeline) -> String {
        let id = &p.stages[self.stage].id;
        match &self.item {
            Some(i) => format!("{id}[{}]", i.index),
            None => id.clone(),
        }
    }
}

pub struct Model<'a> {
    pub pipeline: &'a Pipeline,
    pub ws: &'a Workspace,
    pub stages: Vec<Prepared>,
    dataset_hash: OnceCell<Result<String, String>>,
}

impl<'a> Model<'a> {
    /// Describes every stage executable that exists and checks the
    /// pipeline's params and input names against it. Errors here are
    /// configuration errors (exit code 2).
    pub fn prepare(
        pipeline: &'a Pipeline,
        ws: &'a Workspace,
        infos: &mut StageInfos,
    ) -> anyhow::Result<Model<'a>> {
        let mut stages = Vec::with_capacity(pipeline.stages.len());
        for s in &pipeline.stages {
            let info = infos.get(&s.def.run)?;
            let params = match &info {
                None => Value::Object(s.params.clone()),
                Some(info) => {
                    let exe = s.executable_name();
                    let declared: Vec<&str> = info
                        .describe
                        .inputs
                        .iter()
                        .map(|i| i.name.as_str())
                        .collect();
                    // Checked as written: an input that `dataset.convert`
                    // leaves unwired for this dataset is still declared.
                    for name in s.def.inputs.keys() {
                        if !declared.contains(&name.as_str()) {
                            bail!(
                                "{}: stage '{}' ({exe}) has no input '{name}'; it takes: {}",
                                pipeline.path.display(),
                                s.id,
                                if declared.is_empty() {
                                    "no inputs".to_string()
                                } else {
                                    declared.join(", ")
                                }
                            );
                        }
                    }
                    for i in info.describe.inputs.iter().filter(|i| i.required) {
                        if !s.def.inputs.contains_key(&i.name) {
                            bail!(
                                "{}: stage '{}' ({exe}) needs input '{}'; wire it under `inputs:`",
                                pipeline.path.display(),
                                s.id,
                                i.name
                            );
                        }
                    }
                    let params = params::resolve(&s.id, &exe, &info.describe.params, &s.params)
                        .map_err(|e| anyhow::anyhow!("{}: {e}", pipeline.path.display()))?;
                    infos.check_params(info, &params).map_err(|e| {
                        anyhow::anyhow!("{}: stage '{}': {e}", pipeline.path.display(), s.id)
                    })?;
                    params
                }
            };
            stages.push(Prepared { info, params });
        }
        Ok(Model {
            pipeline,
            ws,
            stages,
            dataset_hash: OnceCell::new(),
        })
    }

    fn dataset_hash(&self, path: &std::path::Path) -> Result<String, String> {
        self.dataset_hash
            .get_or_init(|| {
                cache::hash_external(path)
                    .map_err(|e| format!("dataset.path {}: {e}", path.display()))
            })
            .clone()
    }

    /// Jobs of `stage`, given the outputs of (at least) all its deps.
    pub fn expand(
        &self,
        stage: usize,
        outputs: &[Option<StageOutput>],
    ) -> Result<Vec<JobPlan>, String> {
        let node = &self.pipeline.stages[stage];
        let prepared = &self.stages[stage];
        let Some(info) = &prepared.info else {
            return Err(crate::stageinfo::not_found_message(&node.id, &node.def.run));
        };
        let dep = |d: usize| -> &StageOutput {
            outputs[d]
                .as_ref()
                .expect("expand is only called once every dependency has finished")
        };
        let items: Vec<Option<FanoutItem>> = match &node.foreach {
            None => vec![None],
            Some((src, list)) => {
                let produced = &dep(*src).items[0];
                let values = produced.lists.get(list).ok_or_else(|| {
                    format!(
                        "stage '{}' fans out over {}.{list}, but that artifact ({}) has no list '{list}' (lists: {})",
                        node.id,
                        self.pipeline.stages[*src].id,
                        produced.dir.display(),
                        if produced.lists.is_empty() {
                            "none".to_string()
                        } else {
                            produced.lists.keys().cloned().collect::<Vec<_>>().join(", ")
                        }
                    )
                })?;
                values
                    .iter()
                    .enumerate()
                    .map(|(index, value)| {
                        Some(FanoutItem {
                            index,
                            value: value.clone(),
                        })
                    })
                    .collect()
            }
        };
        let mut jobs = Vec::with_capacity(items.len());
        for item in items {
            let mut inputs = BTreeMap::new();
            let mut hashes = BTreeMap::new();
            for (name, src) in &node.inputs {
                let (r, h) = match src {
                    Source::External(p) => (InputRef::One(p.clone()), vec![self.dataset_hash(p)?]),
                    Source::Stage(d) => {
                        let out = dep(*d);
                        let zipped = out.fanned
                            && node.foreach.is_some()
                            && self.pipeline.stages[*d].foreach == node.foreach;
                        if zipped {
                            // Same fan-out list: item i consumes item i.
                            let i = item.as_ref().expect("fan-out job has an item").index;
                            let p = &out.items[i];
                            (InputRef::One(p.dir.clone()), vec![p.content_hash.clone()])
                        } else if out.fanned {
                            (
                                InputRef::Many(out.items.iter().map(|p| p.dir.clone()).collect()),
                                out.items.iter().map(|p| p.content_hash.clone()).collect(),
                            )
                        } else {
                            let p = &out.items[0];
                            (InputRef::One(p.dir.clone()), vec![p.content_hash.clone()])
                        }
                    }
                };
                inputs.insert(name.clone(), r);
                hashes.insert(name.clone(), h);
            }
            let key = cache::cache_key(
                &node.id,
                &info.identity,
                &prepared.params,
                &hashes,
                item.as_ref(),
            );
            jobs.push(JobPlan {
                stage,
                item,
                key,
                inputs,
                input_hashes: hashes,
                params: prepared.params.clone(),
            });
        }
        Ok(jobs)
    }

    pub fn artifact_dir(&self, job: &JobPlan) -> PathBuf {
        self.ws
            .artifact_dir(&self.pipeline.stages[job.stage].id, &job.key)
    }

    /// The job's published artifact, if complete. `Err` explains why an
    /// existing directory is not usable.
    pub fn lookup(&self, job: &JobPlan) -> Result<Option<Produced>, cache::Unusable> {
        let dir = self.artifact_dir(job);
        if !dir.exists() {
            return Ok(None);
        }
        let d = &self.stages[job.stage]
            .info
            .as_ref()
            .expect("jobs exist only for described stages")
            .describe;
        let m = cache::check_published(&dir, &d.output_kind, d.output_schema, &job.key)?;
        Ok(Some(Produced {
            dir,
            content_hash: m.content_hash,
            lists: m.lists,
        }))
    }
}
