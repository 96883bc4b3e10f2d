//! The Slurm executor: jobs become `sbatch` submissions on the shared
//! filesystem, tracked with `squeue` and `scontrol` only (no `sacct`, which
//! many clusters run without accounting).
//!
//! Jobs the scheduler starts in one round are grouped by stage and resource
//! request and submitted as one `--array=0-(n-1)` (a fan-out of B blocks is
//! one array job of B tasks); a lone job is a plain batch job. The generated
//! job script runs the stage exactly as the local executor does (`EXE --spec
//! SPEC`, output to the job's log) and then writes the exit status to
//! `<stem>.exit` next to the log. That file is the source of truth for the
//! exit code; the stage runs under `urbangs __slurm-task`, which waits for it
//! with `wait4` like the local executor and writes its peak RSS to
//! `<stem>.rss` before the exit file appears, so run records get the same
//! `peak_rss_kib` under both executors; `squeue` only tells us a task has left the queue without
//! writing it (cancelled, timed out, node lost), and `scontrol` says why.
//! Publishing and verifying outputs stays in the scheduler (`run.rs`), which
//! treats a finished Slurm task like a finished local process — so a rerun
//! resubmits only the blocks whose artifacts are missing.

use std::collections::{BTreeSet, HashSet};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use urbangs_artifacts::atomic_file::write_atomic;

use super::{Executor, Exit, Finished, Launch};

/// How often `squeue` is asked (`URBANGS_SLURM_POLL_MS`, default 2000).
const DEFAULT_POLL_MS: u64 = 2000;

/// Hidden `urbangs` subcommand the job script runs the stage under:
/// `urbangs __slurm-task RSS_FILE EXE ARGS...`.
pub const TASK_CMD: &str = "__slurm-task";

/// `urbangs __slurm-task RSS_FILE EXE ARGS...`: runs EXE with the caller's
/// stdio, writes its peak RSS in KiB (wait4's `ru_maxrss`) to RSS_FILE and
/// exits with its exit code (128 + signal when it was killed, as sh does).
pub fn task_main(args: &[String]) -> std::process::ExitCode {
    let [rss_path, exe, rest @ ..] = args else {
        eprintln!("usage: urbangs {TASK_CMD} RSS_FILE EXE [ARGS...]");
        return std::process::ExitCode::from(2);
    };
    let child = match Command::new(exe).args(rest).spawn() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("urbangs {TASK_CMD}: cannot run {exe}: {e}");
            return std::process::ExitCode::from(127);
        }
    };
    let (exit, rss) = super::wait4(child.id() as i32);
    if let Some(kib) = rss {
        let _ = write_atomic(Path::new(rss_path), format!("{kib}\n").as_bytes());
    }
    let code = match exit {
        Exit::Code(c) => c,
        Exit::Signal(s) => 128 + s,
        Exit::NotStarted(msg) => {
            eprintln!("urbangs {TASK_CMD}: {msg}");
            1
        }
    };
    std::process::ExitCode::from(code.clamp(0, 255) as u8)
}

struct Task {
    id: usize,
    /// `123` for a plain job, `123_4` for array task 4.
    job: String,
    exit_path: PathBuf,
    /// Written by `urbangs __slurm-task` before the exit file.
    rss_path: PathBuf,
    slurm_out: PathBuf,
    submitted: Instant,
    /// When `squeue` first stopped listing the task without an exit file.
    gone_since: Option<Instant>,
    device: Option<usize>,
}

pub struct SlurmExecutor {
    poll: Duration,
    /// `--jobs N` becomes the array throttle `%N`.
    throttle: Option<usize>,
    pending: Vec<Launch>,
    tasks: Vec<Task>,
    done: Vec<Finished>,
    last_poll: Option<Instant>,
}

impl SlurmExecutor {
    /// Fails when `sbatch` cannot be run at all, so the user hears it before
    /// any job is planned.
    pub fn new(throttle: Option<usize>) -> anyhow::Result<SlurmExecutor> {
        let out = Command::new("sbatch")
            .arg("--version")
            .stdin(Stdio::null())
            .output()
            .map_err(|e| {
                anyhow::anyhow!(
                    "--executor slurm: cannot run sbatch ({e}); run on a Slurm login node or use --executor local"
                )
            })?;
        if !out.status.success() {
            anyhow::bail!(
                "--executor slurm: `sbatch --version` failed: {}",
                String::from_utf8_lossy(&out.stderr).trim()
            );
        }
        let poll_ms = std::env::var("URBANGS_SLURM_POLL_MS")
            .ok()
            .and_then(|v| v.parse::<u64>().ok())
            .unwrap_or(DEFAULT_POLL_MS)
            .max(10);
        Ok(SlurmExecutor {
            poll: Duration::from_millis(poll_ms),
            throttle,
            pending: Vec::new(),
            tasks: Vec::new(),
            done: Vec::new(),
            last_poll: None,
        })
    }

    /// How long a task may be absent from `squeue` without an exit file
    /// before it counts as lost: the file may lag on a network filesystem.
    fn grace(&self) -> Duration {
        (self.poll * 5).max(Duration::from_secs(3))
    }

    /// Submits everything accepted since the last call, one array per group.
    fn flush(&mut self) {
        let mut pending = std::mem::take(&mut self.pending);
        while !pending.is_empty() {
            let first = &pending[0];
            let key = (
                first.exe.clone(),
                first.spec.stage.clone(),
                first.resources.clone(),
                first.slurm.clone(),
            );
            let (group, rest): (Vec<Launch>, Vec<Launch>) = pending.into_iter().partition(|l| {
                (&l.exe, &l.spec.stage, &l.resources, &l.slurm) == (&key.0, &key.1, &key.2, &key.3)
            });
            pending = rest;
            self.submit(group);
        }
    }

    fn submit(&mut self, group: Vec<Launch>) {
        let fail = |group: &[Launch], msg: String| -> Vec<Finished> {
            group
                .iter()
                .map(|l| Finished {
                    id: l.id,
                    exit: Exit::NotStarted(msg.clone()),
                    wall: Duration::ZERO,
                    peak_rss_kib: None,
                    device: None,
                })
                .collect()
        };
        match self.sbatch(&group) {
            Ok((job_id, exits, slurm_outs)) => {
                let now = Instant::now();
                let array = group.len() > 1;
                for (i, ((l, exit_path), slurm_out)) in
                    group.iter().zip(exits).zip(slurm_outs).enumerate()
                {
                    self.tasks.push(Task {
                        id: l.id,
                        job: if array {
                            format!("{job_id}_{i}")
                        } else {
                            job_id.clone()
                        },
                        rss_path: exit_path.with_extension("rss"),
                        exit_path,
                        slurm_out,
                        submitted: now,
                        gone_since: None,
                        device: gpu_device(l),
                    });
                }
            }
            Err(msg) => {
                let f = fail(&group, msg);
                self.done.extend(f);
            }
        }
    }

    /// Writes specs and the job script, runs sbatch; returns the job id and
    /// each task's exit-file and Slurm-output paths, or sbatch's message.
    #[allow(clippy::type_complexity)]
    fn sbatch(&self, group: &[Launch]) -> Result<(String, Vec<PathBuf>, Vec<PathBuf>), String> {
        let first = &group[0];
        let files = TaskFiles::of(group);
        let s = &first.slurm;
        let cpus = s.cpus.or(first.resources.threads);
        let gpus = s.gpus.unwrap_or(first.resources.gpus);
        let script = job_script(group, &files.exits, cpus, gpus)?;
        let script_path = files.dir.join(format!("{}.sbatch.sh", files.stem));
        std::fs::write(&script_path, script)
            .map_err(|e| format!("cannot write {}: {e}", script_path.display()))?;
        let mut cmd = self.sbatch_command(group, &files, cpus, gpus);
        cmd.arg(&script_path);
        let id = submit(&mut cmd, &first.spec.stage)?;
        Ok((id, files.exits, files.slurm_outs))
    }

    /// `sbatch` with the group's job name, output, array and resources.
    fn sbatch_command(
        &self,
        group: &[Launch],
        files: &TaskFiles,
        cpus: Option<usize>,
        gpus: usize,
    ) -> Command {
        let first = &group[0];
        let s = &first.slurm;
        let array = group.len() > 1;
        let mut cmd = Command::new("sbatch");
        cmd.arg("--parsable")
            .arg(format!("--job-name=urbangs-{}", first.spec.stage))
            .arg(format!(
                "--output={}",
                if array {
                    files.dir.join(format!("{}-array%a.slurm.out", files.stem))
                } else {
                    files.slurm_outs[0].clone()
                }
                .display()
            ));
        if let Ok(cwd) = std::env::current_dir() {
            cmd.arg(format!("--chdir={}", cwd.display()));
        }
        if array {
            let mut a = format!("--array=0-{}", group.len() - 1);
            if let Some(t) = self.throttle {
                a.push_str(&format!("%{t}"));
            }
            cmd.arg(a);
        }
        if let Some(p) = &s.partition {
            cmd.arg(format!("--partition={p}"));
        }
        if let Some(t) = &s.time {
            cmd.arg(format!("--time={t}"));
        }
        match (&s.mem, first.resources.mem) {
            (Some(m), _) => {
                cmd.arg(format!("--mem={m}"));
            }
            (None, Some(bytes)) => {
                cmd.arg(format!("--mem={}M", bytes.div_ceil(1 << 20).max(1)));
            }
            (None, None) => {}
        }
        if let Some(c) = cpus {
            cmd.arg(format!("--cpus-per-task={c}"));
        }
        match (&s.gres, gpus) {
            (Some(g), _) => {
                cmd.arg(format!("--gres={g}"));
            }
            (None, n) if n > 0 => {
                cmd.arg(format!("--gres=gpu:{n}"));
            }
            _ => {}
        }
        if let Some(a) = &s.account {
            cmd.arg(format!("--account={a}"));
        }
        cmd.args(&s.extra_args);
        cmd
    }

    /// Job ids `squeue` still lists (array tasks expanded), or None when
    /// squeue itself failed — then nothing is declared lost this round.
    fn queued(&self) -> Option<HashSet<String>> {
        let out = Command::new("squeue")
            .args(["-h", "-r", "-o", "%i"])
            .stdin(Stdio::null())
            .output()
            .ok()?;
        out.status.success().then(|| {
            String::from_utf8_lossy(&out.stdout)
                .lines()
                .map(|l| l.trim().to_string())
                .collect()
        })
    }

    /// Moves tasks with an exit file, or gone from the queue for longer than
    /// `grace`, to `done`.
    fn poll(&mut self, grace: Duration, cancelled: bool) {
        self.last_poll = Some(Instant::now());
        if self.tasks.is_empty() {
            return;
        }
        let queued = self.queued();
        let mut keep = Vec::new();
        for mut t in std::mem::take(&mut self.tasks) {
            let exit = if let Ok(text) = std::fs::read_to_string(&t.exit_path) {
                Some(match text.trim().parse::<i32>() {
                    Ok(c) if c > 128 && c < 128 + 65 => Exit::Signal(c - 128),
                    Ok(c) => Exit::Code(c),
                    Err(_) => Exit::NotStarted(format!(
                        "{} holds '{}', not an exit code",
                        t.exit_path.display(),
                        text.trim()
                    )),
                })
            } else if queued.as_ref().is_some_and(|q| !q.contains(&t.job)) {
                let since = *t.gone_since.get_or_insert_with(Instant::now);
                (since.elapsed() >= grace).then(|| {
                    if cancelled {
                        Exit::Signal(libc::SIGTERM)
                    } else {
                        Exit::NotStarted(format!(
                            "Slurm job {} ended without reporting an exit status ({}); Slurm's output: {}",
                            t.job,
                            job_state(&t.job),
                            t.slurm_out.display()
                        ))
                    }
                })
            } else {
                None
            };
            match exit {
                Some(exit) => self.done.push(Finished {
                    id: t.id,
                    exit,
                    wall: t.submitted.elapsed(),
                    peak_rss_kib: std::fs::read_to_string(&t.rss_path)
                        .ok()
                        .and_then(|s| s.trim().parse().ok()),
                    device: t.device,
                }),
                None => keep.push(t),
            }
        }
        self.tasks = keep;
    }
}

/// `JobState=… Reason=…` from `scontrol show job`, which keeps finished
/// jobs for MinJobAge (no accounting needed).
fn job_state(job: &str) -> String {
    let out = Command::new("scontrol")
        .args(["show", "job", job])
        .stdin(Stdio::null())
        .output();
    let Ok(out) = out else {
        return "scontrol not available".into();
    };
    let text = String::from_utf8_lossy(&out.stdout);
    let fields: Vec<&str> = text
        .split_whitespace()
        .filter(|w| w.starts_with("JobState=") || w.starts_with("Reason="))
        .collect();
    if fields.is_empty() {
        "Slurm no longer knows the job".into()
    } else {
        fields.join(" ")
    }
}

/// Slurm confines a GPU job to its GPUs; the first one it sees is index 0.
fn gpu_device(l: &Launch) -> Option<usize> {
    (l.slurm.gpus.unwrap_or(l.resources.gpus) > 0 || l.slurm.gres.is_some()).then_some(0)
}

/// Single-quotes a path for sh.
fn quote(p: &Path) -> String {
    format!("'{}'", p.display().to_string().replace('\'', "'\\''"))
}

/// Where a submitted group's files go: next to the first job's log, named
/// after it.
struct TaskFiles {
    dir: PathBuf,
    /// The first job's log stem, which names the script and the outputs.
    stem: String,
    /// Per task: the exit file the job script writes.
    exits: Vec<PathBuf>,
    /// Per task: Slurm's own output.
    slurm_outs: Vec<PathBuf>,
}

impl TaskFiles {
    fn of(group: &[Launch]) -> TaskFiles {
        let first = &group[0];
        let dir = first
            .log_path
            .parent()
            .unwrap_or(Path::new("."))
            .to_path_buf();
        let stem = |l: &Launch| {
            l.log_path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| format!("job{}", l.id))
        };
        let exits: Vec<PathBuf> = group
            .iter()
            .map(|l| dir.join(format!("{}.exit", stem(l))))
            .collect();
        let array = group.len() > 1;
        let slurm_outs: Vec<PathBuf> = (0..group.len())
            .map(|i| {
                dir.join(format!(
                    "{}.slurm.out",
                    if array {
                        format!("{}-array{}", stem(first), i)
                    } else {
                        stem(first)
                    }
                ))
            })
            .collect();
        TaskFiles {
            stem: stem(first),
            dir,
            exits,
            slurm_outs,
        }
    }
}

/// Writes each task's spec (with its device and thread count) and returns
/// the job script: one `case` per array task, run under `urbangs
/// __slurm-task` when the runner's own binary is known, the exit status
/// written last.
fn job_script(
    group: &[Launch],
    exits: &[PathBuf],
    cpus: Option<usize>,
    gpus: usize,
) -> Result<String, String> {
    let s = &group[0].slurm;
    let mut script = String::from(
        "#!/bin/sh\n# Generated by urbangs --executor slurm: one case per array task.\n\
         case \"${SLURM_ARRAY_TASK_ID:-0}\" in\n",
    );
    for (i, (l, exit)) in group.iter().zip(exits).enumerate() {
        let mut spec = l.spec.clone();
        spec.device = gpu_device(l);
        spec.threads = cpus;
        let launch = Launch {
            id: l.id,
            exe: l.exe.clone(),
            spec,
            spec_path: l.spec_path.clone(),
            log_path: l.log_path.clone(),
            resources: l.resources.clone(),
            slurm: l.slurm.clone(),
        };
        launch.write_spec().map_err(|e| format!("{e:#}"))?;
        let _ = std::fs::remove_file(exit);
        let _ = std::fs::remove_file(exit.with_extension("rss"));
        script.push_str(&format!(
            "{i}) exe={}; spec={}; log={}; code={};;\n",
            quote(&l.exe),
            quote(&l.spec_path),
            quote(&l.log_path),
            quote(exit)
        ));
    }
    script.push_str(
        "*) echo \"urbangs: no array task ${SLURM_ARRAY_TASK_ID}\" >&2; exit 2;;\nesac\n",
    );
    if gpus > 0 || s.gres.is_some() {
        script.push_str("export URBANGS_DEVICE=0\n");
    }
    // The runner itself measures the stage (same binary on the shared
    // filesystem); without it the stage runs bare and RSS stays unknown.
    if let Ok(me) = std::env::current_exe() {
        script.push_str(&format!(
            "{} {TASK_CMD} \"${{code%.exit}}.rss\" ",
            quote(&me)
        ));
    }
    script.push_str(
        "\"$exe\" --spec \"$spec\" </dev/null >\"$log\" 2>&1\nrc=$?\n\
         echo \"$rc\" >\"$code.tmp\" && mv \"$code.tmp\" \"$code\"\nexit \"$rc\"\n",
    );
    Ok(script)
}

/// Runs `sbatch` and returns the job id it printed, or why there is none.
fn submit(cmd: &mut Command, stage: &str) -> Result<String, String> {
    let out = cmd
        .stdin(Stdio::null())
        .output()
        .map_err(|e| format!("cannot run sbatch: {e}"))?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() {
        return Err(format!(
            "sbatch rejected stage '{stage}': {}",
            stderr.trim()
        ));
    }
    // `--parsable` prints `ID` or `ID;CLUSTER`.
    let id = stdout.trim().split(';').next().unwrap_or("").to_string();
    if id.is_empty() || !id.bytes().all(|b| b.is_ascii_digit()) {
        return Err(format!(
            "sbatch printed no job id (stdout '{}', stderr '{}')",
            stdout.trim(),
            stderr.trim()
        ));
    }
    Ok(id)
}

impl Executor for SlurmExecutor {
    fn try_start(&mut self, launch: Launch) -> anyhow::Result<Option<Launch>> {
        // Slurm queues what the cluster cannot run yet, so nothing is refused;
        // submission waits for `wait` so a fan-out becomes one array.
        self.pending.push(launch);
        Ok(None)
    }

    fn wait(&mut self, timeout: Duration) -> Vec<Finished> {
        self.flush();
        if self.done.is_empty() {
            let due = self
                .last_poll
                .map_or(Duration::ZERO, |t| self.poll.saturating_sub(t.elapsed()));
            if due > timeout {
                std::thread::sleep(timeout);
            } else {
                std::thread::sleep(due);
                self.poll(self.grace(), false);
            }
        }
        std::mem::take(&mut self.done)
    }

    fn running(&self) -> usize {
        self.pending.len() + self.tasks.len() + self.done.len()
    }

    fn cancel_all(&mut self) -> Vec<Finished> {
        let mut out: Vec<Finished> = std::mem::take(&mut self.done);
        out.extend(self.pending.drain(..).map(|l| Finished {
            id: l.id,
            exit: Exit::Signal(libc::SIGINT),
            wall: Duration::ZERO,
            peak_rss_kib: None,
            device: None,
        }));
        let jobs: BTreeSet<String> = self
            .tasks
            .iter()
            .map(|t| t.job.split('_').next().unwrap_or(&t.job).to_string())
            .collect();
        if !jobs.is_empty() {
            let _ = Command::new("scancel")
                .args(&jobs)
                .stdin(Stdio::null())
                .status();
        }
        let deadline = Instant::now() + Duration::from_secs(15);
        while !self.tasks.is_empty() && Instant::now() < deadline {
            self.poll(Duration::ZERO, true);
            if !self.tasks.is_empty() {
                std::thread::sleep(self.poll.min(Duration::from_millis(200)));
            }
        }
        out.append(&mut self.done);
        out.extend(self.tasks.drain(..).map(|t| Finished {
            id: t.id,
            exit: Exit::Signal(libc::SIGKILL),
            wall: t.submitted.elapsed(),
            peak_rss_kib: None,
            device: t.device,
        }));
        out
    }
}
