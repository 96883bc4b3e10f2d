//! The COLMAP command-line program: finding it, its version (part of the
//! `sfm` stage's identity), command lines, and running one with its output
//! passed through line by line.
//!
//! The program is `$URBANGS_COLMAP` when set, else `colmap` on `PATH`.
//! Every command runs with `QT_QPA_PLATFORM=offscreen` (COLMAP links Qt
//! and would otherwise look for a display).

use std::collections::{BTreeMap, VecDeque};
use std::io::{BufRead, BufReader, Read};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::mpsc;

use super::SfmError;

/// Environment variable naming the COLMAP program.
pub const PROGRAM_ENV: &str = "URBANGS_COLMAP";
/// What to install where COLMAP is missing.
pub const INSTALL_HINT: &str = "install COLMAP: `apt-get install colmap` on Debian or Ubuntu (the package `colmap`), or point URBANGS_COLMAP at the program";
/// Lines of COLMAP's output quoted when a command fails.
const TAIL_LINES: usize = 25;

/// A located COLMAP program and its version line.
#[derive(Clone, Debug)]
pub struct Colmap {
    pub program: PathBuf,
    /// `COLMAP 3.8 (Commit Unknown on Unknown without CUDA)`.
    pub version: String,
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
        Ok(Colmap { program, version })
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
        let status = child
            .wait()
            .map_err(|e| SfmError::Colmap(format!("waiting for colmap {}: {e}", cmd.subcommand)))?;
        if status.success() {
            return Ok(());
        }
        let tail: Vec<String> = tail.into_iter().collect();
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
