//! The COLMAP command-line program: finding it, its version (part of the
//! `sfm` stage's identity), command lines, and running one with its output
//! passed through line by line.
//!
//! The program is `$URBANGS_COLMAP` when set, else `colmap` on `PATH`.
//! Every command runs with `QT_QPA_PLATFORM=offscreen` (COLMAP links Qt
//! and would otherwise look for a display).
//!
//! COLMAP 3.8's worker threads can, rarely, deadlock (seen once in a few
//! dozen matcher runs on a loaded machine: every thread asleep on a futex,
//! for good). A working COLMAP always uses CPU, so a command whose CPU time
//! (Linux `/proc`) stands still for [`Colmap::stall`] is killed and
//! reported as [`SfmError::Stalled`]; the caller may run it again.

use std::collections::{BTreeMap, VecDeque};
use std::io::{BufRead, BufReader, Read};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use super::SfmError;

/// Environment variable naming the COLMAP program.
pub const PROGRAM_ENV: &str = "URBANGS_COLMAP";
/// What to install where COLMAP is missing.
pub const INSTALL_HINT: &str = "install COLMAP: `apt-get install colmap` on Debian or Ubuntu (the package `colmap`), or point URBANGS_COLMAP at the program";
/// Lines of COLMAP's output quoted when a command fails.
const TAIL_LINES: usize = 25;
/// CPU time standing still this long means COLMAP is deadlocked: even
/// reading photos or writing the database uses some CPU every second.
pub const STALL: Duration = Duration::from_secs(60);
const POLL: Duration = Duration::from_millis(500);

/// A located COLMAP program and its version line.
#[derive(Clone, Debug)]
pub struct Colmap {
    pub program: PathBuf,
    /// `COLMAP 3.8 (Commit Unknown on Unknown without CUDA)`.
    pub version: String,
    /// How long a command may use no CPU before it counts as deadlocked.
    pub stall: Duration,
}

/// User plus system CPU ticks of process `pid`, all threads (`None`
/// where `/proc` cannot tell).
fn cpu_ticks(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // After the parenthesised name come state, ppid, ...: utime is the
    // 12th of those fields and stime the 13th.
    let mut rest = stat.rsplit_once(')')?.1.split_whitespace().skip(11);
    let utime: u64 = rest.next()?.parse().ok()?;
    let stime: u64 = rest.next()?.parse().ok()?;
    Some(utime + stime)
}

/// Kills `child` once its CPU time has stood still for `stall` (and sets
/// `stalled`), unless `finished` is set first.
fn watch(
    child: Arc<Mutex<Child>>,
    stall: Duration,
    finished: Arc<AtomicBool>,
    stalled: Arc<AtomicBool>,
) {
    let pid = child.lock().expect("child lock").id();
    let Some(mut last) = cpu_ticks(pid) else {
        return;
    };
    let mut since = Instant::now();
    while !finished.load(Ordering::Relaxed) {
        std::thread::sleep(POLL);
        match cpu_ticks(pid) {
            Some(t) if t != last => (last, since) = (t, Instant::now()),
            Some(_) => {}
            None => return,
        }
        if since.elapsed() >= stall {
            let mut c = child.lock().expect("child lock");
            if matches!(c.try_wait(), Ok(None)) {
                stalled.store(true, Ordering::Relaxed);
                let _ = c.kill();
            }
            return;
        }
    }
}

/// Waits for `child` without holding its lock, so the watchdog can still
/// kill it.
fn wait(child: &Mutex<Child>) -> std::io::Result<ExitStatus> {
    loop {
        if let Some(status) = child.lock().expect("child lock").try_wait()? {
            return Ok(status);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn program() -> PathBuf {
    std::env::var_os(PROGRAM_ENV)
        .filter(|p| !p.is_empty())
        .map_or_else(|| PathBuf::from("colmap"), PathBuf::from)
}

fn base_command(program: &PathBuf) -> Command {
    let mut cmd = Command::new(program);
    cmd.env("QT_QPA_PLATFORM", "offscreen");
    cmd
}

/// The version from `colmap help`: its first line up to ` -- `, with the
/// build line in parentheses that follows it.
fn parse_version(help: &str) -> Option<String> {
    let mut lines = help.lines().map(str::trim).filter(|l| !l.is_empty());
    let first = lines.next()?;
    let name = first.split(" -- ").next()?.trim();
    if !name.starts_with("COLMAP ") {
        return None;
    }
    match lines.next() {
        Some(build) if build.starts_with('(') && build.ends_with(')') => {
            Some(format!("{name} {build}"))
        }
        _ => Some(name.to_owned()),
    }
}

impl Colmap {
    /// Finds COLMAP and reads its version; the error says how to install it.
    pub fn locate() -> Result<Colmap, SfmError> {
        let program = program();
        let out = match base_command(&program).arg("help").output() {
            Ok(o) => o,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(SfmError::Colmap(format!(
                    "COLMAP not found (looked for `{}`); {INSTALL_HINT}",
                    program.display()
                )));
            }
            Err(e) => {
                return Err(SfmError::Colmap(format!(
                    "cannot run `{} help`: {e}",
                    program.display()
                )));
            }
        };
        let text = String::from_utf8_lossy(&out.stdout);
        let version = parse_version(&text).ok_or_else(|| {
            SfmError::Colmap(format!(
                "`{} help` does not print a COLMAP version (first line: {:?}); is it COLMAP? {INSTALL_HINT}",
                program.display(),
                text.lines().next().unwrap_or_default()
            ))
        })?;
        Ok(Colmap {
            program,
            version,
            stall: STALL,
        })
    }

    /// The version for the stage's identity, or why there is none (the
    /// stage then fails when it runs, saying so).
    pub fn identity() -> String {
        match Colmap::locate() {
            Ok(c) => c.version,
            Err(e) => format!("unavailable: {e}"),
        }
    }

    /// Runs `cmd`, handing every line COLMAP prints (stdout and stderr) to
    /// `on_line` as it comes. A failure quotes COLMAP's last lines.
    pub fn run(&self, cmd: &ColmapCommand, on_line: &mut dyn FnMut(&str)) -> Result<(), SfmError> {
        let mut child = base_command(&self.program)
            .args(cmd.args())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| {
                SfmError::Colmap(format!(
                    "cannot start `{} {}`: {e}",
                    self.program.display(),
                    cmd.subcommand
                ))
            })?;
        let (tx, rx) = mpsc::channel::<String>();
        let readers: Vec<_> = [
            child
                .stdout
                .take()
                .map(|s| Box::new(s) as Box<dyn Read + Send>),
            child
                .stderr
                .take()
                .map(|s| Box::new(s) as Box<dyn Read + Send>),
        ]
        .into_iter()
        .flatten()
        .map(|stream| {
            let tx = tx.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(stream).lines() {
                    let Ok(line) = line else { break };
                    if tx.send(line).is_err() {
                        break;
                    }
                }
            })
        })
        .collect();
        drop(tx);
        let child = Arc::new(Mutex::new(child));
        let finished = Arc::new(AtomicBool::new(false));
        let stalled = Arc::new(AtomicBool::new(false));
        let watchdog = {
            let (child, finished, stalled) = (child.clone(), finished.clone(), stalled.clone());
            let stall = self.stall;
            std::thread::spawn(move || watch(child, stall, finished, stalled))
        };
        let mut tail = VecDeque::with_capacity(TAIL_LINES);
        for line in rx {
            on_line(&line);
            if tail.len() == TAIL_LINES {
                tail.pop_front();
            }
            tail.push_back(line);
        }
        for r in readers {
            let _ = r.join();
        }
        let status = wait(&child)
            .map_err(|e| SfmError::Colmap(format!("waiting for colmap {}: {e}", cmd.subcommand)));
        finished.store(true, Ordering::Relaxed);
        let _ = watchdog.join();
        let status = status?;
        let tail: Vec<String> = tail.into_iter().collect();
        if stalled.load(Ordering::Relaxed) {
            return Err(SfmError::Stalled(format!(
                "colmap {} used no CPU for {} s and was stopped; its last lines:\n{}",
                cmd.subcommand,
                self.stall.as_secs(),
                tail.join("\n")
            )));
        }
        if status.success() {
            return Ok(());
        }
        Err(SfmError::Colmap(format!(
            "colmap {} failed ({status}); its last lines:\n{}",
            cmd.subcommand,
            tail.join("\n")
        )))
    }
}

/// One COLMAP invocation: a subcommand and its `--name value` options
/// (kept sorted, so the command line is the same for the same options).
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapCommand {
    pub subcommand: &'static str,
    pub options: BTreeMap<String, String>,
}

impl ColmapCommand {
    pub fn new(subcommand: &'static str) -> ColmapCommand {
        ColmapCommand {
            subcommand,
            options: BTreeMap::new(),
        }
    }

    pub fn set(&mut self, name: &str, value: impl ToString) -> &mut ColmapCommand {
        self.options.insert(name.to_owned(), value.to_string());
        self
    }

    pub fn args(&self) -> Vec<String> {
        let mut a = vec![self.subcommand.to_owned()];
        for (k, v) in &self.options {
            a.push(format!("--{k}"));
            a.push(v.clone());
        }
        a
    }

    /// The command as a shell line, for the log.
    pub fn display(&self) -> String {
        let quote = |s: &str| {
            if !s.is_empty()
                && s.chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-_./=:,+".contains(c))
            {
                s.to_owned()
            } else {
                format!("'{}'", s.replace('\'', r"'\''"))
            }
        };
        std::iter::once("colmap".to_owned())
            .chain(self.args().iter().map(|a| quote(a)))
            .collect::<Vec<_>>()
            .join(" ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn version_comes_from_the_help_banner() {
        let help = "COLMAP 3.8 -- Structure-from-Motion and Multi-View Stereo\n              (Commit Unknown on Unknown without CUDA)\n\nUsage:\n";
        assert_eq!(
            parse_version(help).as_deref(),
            Some("COLMAP 3.8 (Commit Unknown on Unknown without CUDA)")
        );
        assert_eq!(
            parse_version("COLMAP 3.9.1 -- SfM\nUsage:").as_deref(),
            Some("COLMAP 3.9.1")
        );
        assert_eq!(parse_version("usage: something else"), None);
        assert_eq!(parse_version(""), None);
    }

    #[test]
    fn a_command_that_uses_no_cpu_is_stopped_as_stalled() {
        use std::os::unix::fs::PermissionsExt;
        let d = tempfile::tempdir().unwrap();
        let script = d.path().join("colmap");
        std::fs::write(&script, "#!/bin/sh\necho started\nexec sleep 30\n").unwrap();
        std::fs::set_permissions(&script, std::fs::Permissions::from_mode(0o755)).unwrap();
        let c = Colmap {
            program: script.clone(),
            version: "test".into(),
            stall: Duration::from_secs(2),
        };
        let start = Instant::now();
        let mut lines = Vec::new();
        let e = c
            .run(&ColmapCommand::new("mapper"), &mut |l| {
                lines.push(l.to_owned())
            })
            .unwrap_err();
        assert!(matches!(e, SfmError::Stalled(_)), "{e}");
        assert!(e.to_string().contains("used no CPU for 2 s"), "{e}");
        assert_eq!(lines, ["started"]);
        assert!(start.elapsed() < Duration::from_secs(20));

        // A command that fails is a failure, not a stall.
        std::fs::write(&script, "#!/bin/sh\necho oops\nexit 3\n").unwrap();
        let e = c
            .run(&ColmapCommand::new("mapper"), &mut |_| {})
            .unwrap_err();
        assert!(matches!(e, SfmError::Colmap(_)), "{e}");
        assert!(
            e.to_string().contains("failed (exit status: 3)") && e.to_string().contains("oops"),
            "{e}"
        );
    }

    #[test]
    fn command_lines_are_sorted_and_quoted_for_the_log() {
        let mut c = ColmapCommand::new("mapper");
        c.set("output_path", "/w/my sparse")
            .set("Mapper.num_threads", 2);
        assert_eq!(
            c.args(),
            [
                "mapper",
                "--Mapper.num_threads",
                "2",
                "--output_path",
                "/w/my sparse"
            ]
        );
        assert_eq!(
            c.display(),
            "colmap mapper --Mapper.num_threads 2 --output_path '/w/my sparse'"
        );
    }
}
