//! Executors run jobs. [`Executor`] is the seam between the scheduler and
//! where processes live: [`LocalExecutor`] runs them as child processes on
//! this machine; [`SlurmExecutor`] implements the same trait by submitting
//! `sbatch` arrays and polling `squeue` (module `slurm`).
//!
//! Local jobs run in their own process group (so Ctrl-C reaches the runner
//! only, and cancelling kills the whole group) with `PR_SET_PDEATHSIG`, so a
//! `kill -9` of the runner does not leave orphans writing into the
//! workspace. Peak RSS comes from `wait4`.

use std::collections::HashMap;
use std::fs::File;
use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, channel};
use std::time::{Duration, Instant};

use anyhow::Context;
use urbangs_artifacts::protocol::StageSpec;

use crate::pipeline::{Resources, SlurmOpts};

mod slurm;
pub use slurm::SlurmExecutor;
pub use slurm::{TASK_CMD as SLURM_TASK_CMD, task_main as slurm_task_main};

/// A job ready to start.
pub struct Launch {
    pub id: usize,
    pub exe: PathBuf,
    /// Written by the executor once it has filled in `device` and `threads`.
    pub spec: StageSpec,
    pub spec_path: PathBuf,
    pub log_path: PathBuf,
    pub resources: Resources,
    pub slurm: SlurmOpts,
}

impl Launch {
    /// Writes `spec` where the stage's `--spec` flag will point.
    fn write_spec(&self) -> anyhow::Result<()> {
        let text = serde_json::to_string_pretty(&self.spec)?;
        std::fs::write(&self.spec_path, text)
            .with_context(|| format!("cannot write {}", self.spec_path.display()))
    }
}

#[derive(Clone, Debug)]
pub enum Exit {
    Code(i32),
    Signal(i32),
    /// The process could not be started.
    NotStarted(String),
}

impl Exit {
    pub fn success(&self) -> bool {
        matches!(self, Exit::Code(0))
    }

    pub fn describe(&self) -> String {
        match self {
            Exit::Code(c) => format!("exit code {c}"),
            Exit::Signal(s) => format!("killed by signal {s}"),
            Exit::NotStarted(e) => format!("could not start: {e}"),
        }
    }
}

#[derive(Clone, Debug)]
pub struct Finished {
    pub id: usize,
    pub exit: Exit,
    pub wall: Duration,
    pub peak_rss_kib: Option<u64>,
    pub device: Option<usize>,
}

pub trait Executor {
    /// Starts `launch` now, or hands it back when resources are busy.
    fn try_start(&mut self, launch: Launch) -> anyhow::Result<Option<Launch>>;
    /// Jobs that finished within `timeout`.
    fn wait(&mut self, timeout: Duration) -> Vec<Finished>;
    fn running(&self) -> usize;
    /// Terminates every running job and waits for it; returns their results.
    fn cancel_all(&mut self) -> Vec<Finished>;
    /// Things worth telling the user once the run is over (e.g. that jobs
    /// were held back for memory).
    fn notes(&self) -> &[String] {
        &[]
    }
}

/// Capacity of this machine as the local executor sees it.
#[derive(Clone, Debug)]
pub struct Capacity {
    pub jobs: usize,
    pub threads: usize,
    pub gpus: usize,
    pub mem: u64,
}

impl Capacity {
    pub fn detect(jobs: Option<usize>, gpus: Option<usize>) -> Capacity {
        let threads = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1);
        Capacity {
            jobs: jobs.unwrap_or(threads).max(1),
            threads,
            // One slot by default: a GPU, or the software adapter, is shared
            // by serialising `gpus: 1` jobs rather than oversubscribing it.
            gpus: gpus.unwrap_or(1),
            mem: total_memory().unwrap_or(u64::MAX),
        }
    }
}

fn total_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

struct Held {
    pgid: i32,
    threads: usize,
    gpus: Vec<usize>,
    mem: u64,
}

pub struct LocalExecutor {
    cap: Capacity,
    free_gpus: Vec<bool>,
    threads_used: usize,
    mem_used: u64,
    running: HashMap<usize, Held>,
    tx: Sender<Finished>,
    rx: Receiver<Finished>,
    /// Warnings about requests this machine can never satisfy, printed once.
    pub notes: Vec<String>,
}

impl LocalExecutor {
    pub fn new(cap: Capacity) -> LocalExecutor {
        let (tx, rx) = channel();
        LocalExecutor {
            free_gpus: vec![true; cap.gpus],
            cap,
            threads_used: 0,
            mem_used: 0,
            running: HashMap::new(),
            tx,
            rx,
            notes: Vec::new(),
        }
    }

    /// A request larger than the machine is clamped (it then runs alone)
    /// instead of waiting forever.
    fn note(&mut self, msg: String) {
        if !self.notes.contains(&msg) {
            self.notes.push(msg);
        }
    }

    fn clamp(&mut self, stage: &str, r: &Resources) -> (usize, usize, u64) {
        let threads = r.threads.unwrap_or(1).max(1);
        let mem = r.mem.unwrap_or(0);
        let mut t = threads;
        if threads > self.cap.threads {
            self.note(format!(
                "stage '{stage}' asks for {threads} threads, this machine has {}; running it with all of them",
                self.cap.threads
            ));
            t = self.cap.threads;
        }
        let mut g = r.gpus;
        if r.gpus > self.cap.gpus {
            self.note(format!(
                "stage '{stage}' asks for {} GPU slot(s), {} configured (--gpus); giving it all of them",
                r.gpus, self.cap.gpus
            ));
            g = self.cap.gpus;
        }
        let m = mem.min(self.cap.mem);
        (t, g, m)
    }

    fn fits(&self, threads: usize, gpus: usize, mem: u64) -> bool {
        self.running.len() < self.cap.jobs
            && self.threads_used + threads <= self.cap.threads.max(1)
            && self.free_gpus.iter().filter(|f| **f).count() >= gpus
            && self.mem_used.saturating_add(mem) <= self.cap.mem
    }

    fn release(&mut self, id: usize) {
        if let Some(h) = self.running.remove(&id) {
            self.threads_used -= h.threads;
            self.mem_used -= h.mem;
            for g in h.gpus {
                self.free_gpus[g] = true;
            }
        }
    }
}

impl Executor for LocalExecutor {
    fn notes(&self) -> &[String] {
        &self.notes
    }

    fn try_start(&mut self, mut launch: Launch) -> anyhow::Result<Option<Launch>> {
        let (threads, gpus, mem) = self.clamp(&launch.spec.stage, &launch.resources.clone());
        // Threads are accounted only when declared; an undeclared stage counts as one.
        if !self.fits(threads, gpus, mem) {
            return Ok(Some(launch));
        }
        let slots: Vec<usize> = (0..self.free_gpus.len())
            .filter(|&g| self.free_gpus[g])
            .take(gpus)
            .collect();
        launch.spec.device = slots.first().copied();
        launch.spec.threads = launch.resources.threads.map(|_| threads);
        launch.write_spec()?;
        let log = File::create(&launch.log_path)
            .with_context(|| format!("cannot create {}", launch.log_path.display()))?;
        let log2 = log.try_clone()?;

        let mut cmd = Command::new(&launch.exe);
        cmd.arg("--spec")
            .arg(&launch.spec_path)
            .stdin(Stdio::null())
            .stdout(log)
            .stderr(log2)
            .process_group(0);
        if let Some(d) = launch.spec.device {
            cmd.env("URBANGS_DEVICE", d.to_string());
        }
        // SAFETY: only async-signal-safe calls between fork and exec.
        let parent = std::process::id() as i32;
        unsafe {
            cmd.pre_exec(move || {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                if libc::getppid() != parent {
                    libc::_exit(137);
                }
                Ok(())
            });
        }
        let id = launch.id;
        let device = launch.spec.device;
        let tx = self.tx.clone();
        let (pid_tx, pid_rx) = channel::<Result<i32, String>>();
        // The child is spawned *and* reaped by this thread: PDEATHSIG fires
        // when the spawning thread exits, so it must outlive the child.
        std::thread::spawn(move || {
            let start = Instant::now();
            let child = match cmd.spawn() {
                Ok(c) => c,
                Err(e) => {
                    let msg = format!("{}: {e}", launch.exe.display());
                    let _ = pid_tx.send(Err(msg.clone()));
                    let _ = tx.send(Finished {
                        id,
                        exit: Exit::NotStarted(msg),
                        wall: start.elapsed(),
                        peak_rss_kib: None,
                        device,
                    });
                    return;
                }
            };
            let pid = child.id() as i32;
            let _ = pid_tx.send(Ok(pid));
            let (exit, rss) = wait4(pid);
            let _ = tx.send(Finished {
                id,
                exit,
                wall: start.elapsed(),
                peak_rss_kib: rss,
                device,
            });
        });
        let pgid = match pid_rx.recv() {
            Ok(Ok(pid)) => pid,
            // Failed to start: the thread has already reported it.
            _ => 0,
        };
        for &g in &slots {
            self.free_gpus[g] = false;
        }
        self.threads_used += threads;
        self.mem_used += mem;
        self.running.insert(
            id,
            Held {
                pgid,
                threads,
                gpus: slots,
                mem,
            },
        );
        Ok(None)
    }

    fn wait(&mut self, timeout: Duration) -> Vec<Finished> {
        let mut out = Vec::new();
        match self.rx.recv_timeout(timeout) {
            Ok(f) => out.push(f),
            Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => {}
        }
        while let Ok(f) = self.rx.try_recv() {
            out.push(f);
        }
        for f in &out {
            self.release(f.id);
        }
        out
    }

    fn running(&self) -> usize {
        self.running.len()
    }

    fn cancel_all(&mut self) -> Vec<Finished> {
        let signal_all = |running: &HashMap<usize, Held>, sig| {
            for h in running.values().filter(|h| h.pgid > 0) {
                // SAFETY: plain syscall; a negative pid addresses the group.
                unsafe {
                    libc::kill(-h.pgid, sig);
                }
            }
        };
        signal_all(&self.running, libc::SIGTERM);
        let mut out = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(5);
        while self.running() > 0 && Instant::now() < deadline {
            out.extend(self.wait(Duration::from_millis(50)));
        }
        if self.running() > 0 {
            signal_all(&self.running, libc::SIGKILL);
            while self.running() > 0 {
                out.extend(self.wait(Duration::from_millis(100)));
            }
        }
        out
    }
}

/// Waits for `pid`, returning its exit and peak RSS (KiB).
fn wait4(pid: i32) -> (Exit, Option<u64>) {
    let mut status: libc::c_int = 0;
    // SAFETY: zeroed rusage is a valid out-parameter.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    loop {
        // SAFETY: pointers are to live locals.
        let r = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
        if r == pid {
            break;
        }
        let err = std::io::Error::last_os_error();
        if err.kind() != std::io::ErrorKind::Interrupted {
            return (Exit::NotStarted(format!("wait4 failed: {err}")), None);
        }
    }
    let exit = if libc::WIFEXITED(status) {
        Exit::Code(libc::WEXITSTATUS(status))
    } else if libc::WIFSIGNALED(status) {
        Exit::Signal(libc::WTERMSIG(status))
    } else {
        Exit::Code(-1)
    };
    (exit, Some(usage.ru_maxrss.max(0) as u64))
}
