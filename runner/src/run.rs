//! `urbangs run`: the scheduler. Walks the DAG in topological order,
//! expands a stage once its inputs exist (fan-out lists are only known
//! then), takes cached artifacts as they are, starts the rest on the
//! executor, and publishes each verified output by one atomic rename.
//! Independent work continues after a failure (so the other fan-out items
//! of a failed block are cached for the next run); dependents of a failure
//! are blocked.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use urbangs_artifacts::protocol::StageSpec;

use crate::cache::{self, Unusable};
use crate::executor::{Executor, Finished, Launch};
use crate::jobs::{JobPlan, Model, Produced, StageOutput};
use crate::progress::Progress;
use crate::record::{JobRecord, JobState, RunRecord, RunStatus};
use crate::signals;
use crate::workspace;

pub struct RunOptions {
    /// Stages to consider (`--until` and its ancestors, or all).
    pub needed: Vec<bool>,
    /// Stages to rerun even when cached (`--force`, `--from` + descendants).
    pub forced: Vec<bool>,
    pub args: Vec<String>,
    /// Tags the run record when this run is one entry of a batch.
    pub batch: Option<crate::batch::BatchTag>,
}

enum St {
    Waiting,
    Active {
        outs: Vec<Option<Produced>>,
        remaining: usize,
        failed: bool,
    },
    Done(StageOutput),
    Failed,
    Blocked,
}

struct Running {
    job: JobPlan,
    label: String,
    record: usize,
    staging: PathBuf,
    log: PathBuf,
}

pub struct Outcome {
    pub status: RunStatus,
    pub record_path: PathBuf,
}

/// File-name form of a job label: `refine[3]` → `refine.3`.
fn file_stem(label: &str) -> String {
    label.replace('[', ".").replace(']', "")
}

pub fn run(
    model: &Model,
    opts: &RunOptions,
    exec: &mut dyn Executor,
    progress: &mut Progress,
) -> anyhow::Result<Outcome> {
    let mut s = Scheduler::start(model, opts, progress)?;
    let mut interrupted = false;
    loop {
        if signals::received().is_some() {
            interrupted = true;
            s.cancel_running(exec, progress);
            break;
        }
        if s.expand_ready(progress) {
            s.save()?;
            // A stage that finished from cache may unblock others at once.
            continue;
        }
        s.start_queued(exec, progress)?;
        if s.queue.is_empty() && exec.running() == 0 {
            break;
        }
        if exec.running() == 0 {
            // Nothing running yet nothing fits: the executor refused a job
            // it can never run. Clamping in the executor prevents this.
            anyhow::bail!("internal error: no job can be started");
        }
        s.collect_finished(exec, progress)?;
        progress.tick();
    }
    s.finish(interrupted, progress)
}

/// The state of one run: each stage's progress, the jobs waiting for the
/// executor and those on it, and the run record they are written into.
struct Scheduler<'a, 'm> {
    model: &'a Model<'m>,
    opts: &'a RunOptions,
    run_id: String,
    log_dir: PathBuf,
    record: RunRecord,
    st: Vec<St>,
    outputs: Vec<Option<StageOutput>>,
    /// Jobs not started yet, with their slot in the stage's outputs.
    queue: Vec<(JobPlan, usize)>,
    running: HashMap<usize, Running>,
    next_id: usize,
}

impl<'a, 'm> Scheduler<'a, 'm> {
    /// Creates the log directory and saves the first run record.
    fn start(
        model: &'a Model<'m>,
        opts: &'a RunOptions,
        progress: &mut Progress,
    ) -> anyhow::Result<Self> {
        let p = model.pipeline;
        let ws = model.ws;
        let run_id = workspace::new_run_id();
        let log_dir = ws.log_dir(&run_id);
        std::fs::create_dir_all(&log_dir)
            .with_context(|| format!("cannot create {}", log_dir.display()))?;
        let mut record = RunRecord {
            run_id: run_id.clone(),
            // Absolute, so `urbangs report` can replay the run from anywhere.
            pipeline: std::fs::canonicalize(&p.path).unwrap_or_else(|_| p.path.clone()),
            workspace: ws.root.clone(),
            args: opts.args.clone(),
            started_unix: workspace::unix_now(),
            finished_unix: None,
            status: RunStatus::Running,
            executed: 0,
            cached: 0,
            failed: 0,
            jobs: Vec::new(),
            batch: opts.batch.clone(),
        };
        let record_path = record.save(&ws.runs())?;
        progress.line(&format!(
            "run {run_id}: workspace {}, record {}",
            ws.root.display(),
            record_path.display()
        ));
        let n = p.stages.len();
        Ok(Scheduler {
            model,
            opts,
            run_id,
            log_dir,
            record,
            st: (0..n).map(|_| St::Waiting).collect(),
            outputs: vec![None; n],
            queue: Vec::new(),
            running: HashMap::new(),
            next_id: 0,
        })
    }

    fn save(&mut self) -> anyhow::Result<PathBuf> {
        Ok(self.record.save(&self.model.ws.runs())?)
    }

    /// Stops what runs; nothing partial is published.
    fn cancel_running(&mut self, exec: &mut dyn Executor, progress: &mut Progress) {
        progress.line("interrupted: stopping running stages; nothing partial is published");
        for f in exec.cancel_all() {
            if let Some(r) = self.running.remove(&f.id) {
                progress.finish(f.id);
                let _ = std::fs::remove_dir_all(&r.staging);
                let j = &mut self.record.jobs[r.record];
                fill_exit(j, &f);
                j.state = JobState::Interrupted;
                j.error = Some("interrupted".into());
            }
        }
    }

    /// Expands every stage whose dependencies have all finished (or blocks
    /// it when one failed); true when any stage changed state.
    fn expand_ready(&mut self, progress: &mut Progress) -> bool {
        let p = self.model.pipeline;
        let mut changed = false;
        for &s in &p.order {
            if !self.opts.needed[s] || !matches!(self.st[s], St::Waiting) {
                continue;
            }
            let deps = p.stages[s].deps();
            if deps
                .iter()
                .any(|&d| matches!(self.st[d], St::Failed | St::Blocked))
            {
                self.st[s] = St::Blocked;
                changed = true;
                let mut j = JobRecord::new(&p.stages[s].id, None, JobState::Blocked);
                j.error = Some("an upstream stage failed".into());
                self.record.jobs.push(j);
                progress.line(&format!(
                    "[{}] blocked: an upstream stage failed",
                    p.stages[s].id
                ));
                continue;
            }
            if !deps.iter().all(|&d| matches!(self.st[d], St::Done(_))) {
                continue;
            }
            changed = true;
            self.expand_stage(s, progress);
        }
        changed
    }

    /// Turns stage `s` into jobs: cached ones are taken as they are, the
    /// rest are queued.
    fn expand_stage(&mut self, s: usize, progress: &mut Progress) {
        let p = self.model.pipeline;
        let jobs = match self.model.expand(s, &self.outputs) {
            Ok(jobs) => jobs,
            Err(msg) => {
                progress.line(&format!("[{}] FAILED: {msg}", p.stages[s].id));
                let mut j = JobRecord::new(&p.stages[s].id, None, JobState::Failed);
                j.error = Some(msg);
                self.record.jobs.push(j);
                self.st[s] = St::Failed;
                return;
            }
        };
        let fanned = p.stages[s].foreach.is_some();
        if fanned {
            progress.line(&format!(
                "[{}] fans out over {} item(s)",
                p.stages[s].id,
                jobs.len()
            ));
        }
        let mut outs = vec![None; jobs.len()];
        let mut remaining = 0;
        let mut modified = false;
        for (i, job) in jobs.into_iter().enumerate() {
            if !self.opts.forced[s] {
                match self.cached(s, &job, progress) {
                    Cached::Usable(prod) => {
                        outs[i] = Some(prod);
                        continue;
                    }
                    Cached::Modified => {
                        modified = true;
                        continue;
                    }
                    Cached::Absent => {}
                }
            }
            remaining += 1;
            self.queue.push((job, i));
        }
        self.st[s] = match (remaining, modified) {
            (0, true) => St::Failed,
            (0, false) => St::Done(collect(fanned, outs)),
            _ => St::Active {
                outs,
                remaining,
                failed: modified,
            },
        };
        if let St::Done(o) = &self.st[s] {
            self.outputs[s] = Some(o.clone());
        }
    }

    /// What the workspace holds for `job` of stage `s`, recorded: a usable
    /// artifact, one changed after it was published (the job fails), or
    /// nothing usable (the job runs).
    fn cached(&mut self, s: usize, job: &JobPlan, progress: &mut Progress) -> Cached {
        let p = self.model.pipeline;
        let label = job.label(p);
        match self.model.lookup(job) {
            Ok(Some(prod)) => {
                progress.line(&format!("[{label}] cached {}", prod.dir.display()));
                let mut j = JobRecord::new(
                    &p.stages[s].id,
                    job.item.as_ref().map(|i| i.index),
                    JobState::Cached,
                );
                j.key = Some(job.key.clone());
                j.artifact = Some(prod.dir.clone());
                self.record.jobs.push(j);
                Cached::Usable(prod)
            }
            Ok(None) => Cached::Absent,
            Err(Unusable::Stale(why)) => {
                progress.line(&format!(
                    "[{label}] the published artifact is not usable ({why}); rerunning"
                ));
                Cached::Absent
            }
            Err(Unusable::Modified(why)) => {
                let msg = format!("{why} (`urbangs run --force {}`)", p.stages[s].id);
                progress.line(&format!("[{label}] FAILED: {msg}"));
                let mut j = JobRecord::new(
                    &p.stages[s].id,
                    job.item.as_ref().map(|i| i.index),
                    JobState::Failed,
                );
                j.key = Some(job.key.clone());
                j.error = Some(msg);
                self.record.jobs.push(j);
                Cached::Modified
            }
        }
    }

    /// Starts what the executor has room for, in plan order.
    fn start_queued(
        &mut self,
        exec: &mut dyn Executor,
        progress: &mut Progress,
    ) -> anyhow::Result<()> {
        let (p, ws) = (self.model.pipeline, self.model.ws);
        let mut i = 0;
        while i < self.queue.len() {
            let (job, _) = &self.queue[i];
            let id = self.next_id;
            let launch = make_launch(self.model, job, id, &self.run_id, &self.log_dir);
            match exec.try_start(launch)? {
                Some(_) => i += 1,
                None => {
                    self.next_id += 1;
                    let (job, _slot) = self.queue.remove(i);
                    let label = job.label(p);
                    let stem = file_stem(&label);
                    let log = self.log_dir.join(format!("{stem}.log"));
                    progress.line(&format!("[{label}] running (log {})", log.display()));
                    progress.start(
                        id,
                        &label,
                        self.log_dir.join(format!("{stem}.events.jsonl")),
                    );
                    let mut j = JobRecord::new(
                        &p.stages[job.stage].id,
                        job.item.as_ref().map(|i| i.index),
                        JobState::Running,
                    );
                    j.key = Some(job.key.clone());
                    j.log = Some(log.clone());
                    self.record.jobs.push(j);
                    let staging = ws.partial_dir(&p.stages[job.stage].id, &job.key, &self.run_id);
                    self.running.insert(
                        id,
                        Running {
                            job,
                            label,
                            record: self.record.jobs.len() - 1,
                            staging,
                            log,
                        },
                    );
                    self.save()?;
                }
            }
        }
        Ok(())
    }

    /// Waits briefly for jobs to finish, then verifies and publishes each
    /// (or records why it failed) and completes the stages they finish.
    fn collect_finished(
        &mut self,
        exec: &mut dyn Executor,
        progress: &mut Progress,
    ) -> anyhow::Result<()> {
        let p = self.model.pipeline;
        for f in exec.wait(Duration::from_millis(100)) {
            let Some(r) = self.running.remove(&f.id) else {
                continue;
            };
            progress.finish(f.id);
            let s = r.job.stage;
            let result = finish_job(self.model, &r, &f, progress);
            let j = &mut self.record.jobs[r.record];
            fill_exit(j, &f);
            let St::Active {
                outs,
                remaining,
                failed,
            } = &mut self.st[s]
            else {
                unreachable!("a running job's stage is active");
            };
            *remaining -= 1;
            let slot = r.job.item.as_ref().map_or(0, |i| i.index);
            match result {
                Ok(prod) => {
                    j.state = JobState::Executed;
                    j.error = None;
                    j.artifact = Some(prod.dir.clone());
                    outs[slot] = Some(prod);
                }
                Err(msg) => {
                    j.state = JobState::Failed;
                    j.error = Some(msg);
                    *failed = true;
                }
            }
            if *remaining == 0 {
                self.st[s] = if *failed {
                    St::Failed
                } else {
                    let o = collect(p.stages[s].foreach.is_some(), std::mem::take(outs));
                    self.outputs[s] = Some(o.clone());
                    St::Done(o)
                };
            }
            self.save()?;
        }
        Ok(())
    }

    /// The run's status, its jobs in pipeline order, the final record.
    fn finish(mut self, interrupted: bool, progress: &mut Progress) -> anyhow::Result<Outcome> {
        let p = self.model.pipeline;
        let record = &mut self.record;
        record.status = if interrupted {
            RunStatus::Interrupted
        } else if record
            .jobs
            .iter()
            .any(|j| matches!(j.state, JobState::Failed | JobState::Blocked))
        {
            RunStatus::Failed
        } else {
            RunStatus::Ok
        };
        record.finished_unix = Some(workspace::unix_now());
        record.jobs.sort_by_key(|j| {
            (
                p.order
                    .iter()
                    .position(|&s| p.stages[s].id == j.stage)
                    .unwrap_or(usize::MAX),
                j.item,
            )
        });
        let record_path = self.save()?;
        let record = &self.record;
        progress.line(&format!(
            "run {}: {} executed, {} cached, {} failed{}",
            self.run_id,
            record.executed,
            record.cached,
            record.failed,
            match record.status {
                RunStatus::Interrupted => " (interrupted)",
                _ => "",
            }
        ));
        Ok(Outcome {
            status: record.status,
            record_path,
        })
    }
}

/// What [`Scheduler::cached`] found.
enum Cached {
    Usable(Produced),
    Modified,
    Absent,
}

fn collect(fanned: bool, outs: Vec<Option<Produced>>) -> StageOutput {
    StageOutput {
        fanned,
        items: outs
            .into_iter()
            .map(|o| o.expect("every job of a finished stage produced an artifact"))
            .collect(),
    }
}

fn make_launch(model: &Model, job: &JobPlan, id: usize, run_id: &str, log_dir: &Path) -> Launch {
    let p = model.pipeline;
    let node = &p.stages[job.stage];
    let info = model.stages[job.stage]
        .info
        .as_ref()
        .expect("jobs exist only for described stages");
    let stem = file_stem(&job.label(p));
    let spec = StageSpec {
        stage: node.id.clone(),
        run: node.def.run.clone(),
        inputs: job.inputs.clone(),
        input_hashes: job.input_hashes.clone(),
        params: job.params.clone(),
        item: job.item.clone(),
        out_dir: model.ws.partial_dir(&node.id, &job.key, run_id),
        work_dir: model.ws.work_dir(&node.id, &job.key),
        events: Some(log_dir.join(format!("{stem}.events.jsonl"))),
        cache_key: Some(job.key.clone()),
        threads: None,
        device: None,
        run_record: Some(RunRecord::path(&model.ws.runs(), run_id)),
    };
    Launch {
        id,
        exe: info.exe.clone(),
        spec,
        spec_path: log_dir.join(format!("{stem}.spec.json")),
        log_path: log_dir.join(format!("{stem}.log")),
        resources: node.def.resources.clone(),
        slurm: node.def.slurm.clone(),
    }
}

fn fill_exit(j: &mut JobRecord, f: &Finished) {
    use crate::executor::Exit;
    j.wall_s = Some(f.wall.as_secs_f64());
    j.peak_rss_kib = f.peak_rss_kib;
    j.device = f.device;
    match &f.exit {
        Exit::Code(c) => j.exit_code = Some(*c),
        Exit::Signal(s) => j.signal = Some(*s),
        Exit::NotStarted(_) => {}
    }
}

/// Verifies and publishes a finished job, or explains why it failed.
fn finish_job(
    model: &Model,
    r: &Running,
    f: &Finished,
    progress: &Progress,
) -> Result<Produced, String> {
    let info = model.stages[r.job.stage]
        .info
        .as_ref()
        .expect("jobs exist only for described stages");
    let wall = f.wall.as_secs_f64();
    let fail = |why: String| {
        let _ = std::fs::remove_dir_all(&r.staging);
        progress.line(&format!("[{}] FAILED after {wall:.1}s: {why}", r.label));
        why
    };
    if !f.exit.success() {
        let tail = log_tail(&r.log, 12);
        if !tail.is_empty() {
            progress.line(&format!("[{}] last lines of its log:\n{tail}", r.label));
        }
        return Err(fail(format!(
            "{} ({}); log: {}",
            f.exit.describe(),
            info.exe.display(),
            r.log.display()
        )));
    }
    let d = &info.describe;
    let m = cache::verify_output(
        &r.staging,
        &d.output_kind,
        d.output_schema,
        &r.job.key,
        &d.outputs,
    )
    .map_err(&fail)?;
    let dest = model.artifact_dir(&r.job);
    publish(&r.staging, &dest).map_err(|e| fail(format!("{e:#}")))?;
    // The work directory only serves to resume this key; it is done.
    let _ = std::fs::remove_dir_all(r.job_work_dir(model));
    progress.line(&format!(
        "[{}] done in {wall:.1}s → {}",
        r.label,
        dest.display()
    ));
    Ok(Produced {
        dir: dest,
        content_hash: m.content_hash,
        lists: m.lists,
    })
}

impl Running {
    fn job_work_dir(&self, model: &Model) -> PathBuf {
        model
            .ws
            .work_dir(&model.pipeline.stages[self.job.stage].id, &self.job.key)
    }
}

/// Atomic rename into place; a forced rerun first moves the old artifact
/// aside under a `.partial-` name, which a crash leaves for the sweep.
fn publish(staging: &Path, dest: &Path) -> anyhow::Result<()> {
    let parent = dest.parent().expect("artifact dirs have a parent");
    std::fs::create_dir_all(parent)?;
    if dest.exists() {
        let name = dest
            .file_name()
            .expect("artifact dir name")
            .to_string_lossy();
        let old = parent.join(format!(
            "{}old-{name}-{}",
            workspace::PARTIAL_PREFIX,
            std::process::id()
        ));
        std::fs::rename(dest, &old)
            .with_context(|| format!("moving the old {} aside", dest.display()))?;
        std::fs::rename(staging, dest).with_context(|| format!("publishing {}", dest.display()))?;
        std::fs::remove_dir_all(&old).with_context(|| format!("removing {}", old.display()))?;
    } else {
        std::fs::rename(staging, dest).with_context(|| format!("publishing {}", dest.display()))?;
    }
    Ok(())
}

fn log_tail(path: &Path, lines: usize) -> String {
    let Ok(text) = std::fs::read_to_string(path) else {
        return String::new();
    };
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..]
        .iter()
        .map(|l| format!("    {l}"))
        .collect::<Vec<_>>()
        .join("\n")
}
