//! A private single-node Slurm for the tests that drive `--executor slurm`
//! (`tests/slurm/start-slurm.sh`, Debian `slurm-wlm` + `munge`), shared by
//! `runner_slurm.rs` and `pipeline_slurm.rs`. `Slurm::start` skips, loudly,
//! when the Slurm binaries are missing, unless `URBANGS_REQUIRE_SLURM=1`.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

use super::runner_common::{Env, Run};

fn scripts() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("slurm")
}

/// A private Slurm; stopped (only the daemons it started) on drop.
pub struct Slurm {
    dir: tempfile::TempDir,
    conf: PathBuf,
}

impl Slurm {
    pub fn start(test: &str) -> Option<Slurm> {
        let have = ["sbatch", "slurmctld", "slurmd", "munged"].iter().all(|b| {
            Command::new("sh")
                .args(["-c", &format!("command -v {b}")])
                .output()
                .is_ok_and(|o| o.status.success())
        });
        if !have {
            assert!(
                std::env::var("URBANGS_REQUIRE_SLURM").as_deref() != Ok("1"),
                "URBANGS_REQUIRE_SLURM=1 but Slurm is not installed (apt-get install -y slurm-wlm munge)"
            );
            eprintln!(
                "SKIPPED {test}: Slurm binaries missing (apt-get install -y slurm-wlm munge)"
            );
            return None;
        }
        let dir = tempfile::tempdir().unwrap();
        let out = Command::new(scripts().join("start-slurm.sh"))
            .arg(dir.path())
            .output()
            .unwrap();
        let conf = dir.path().join("slurm.conf");
        let s = Slurm { dir, conf };
        assert!(
            out.status.success(),
            "start-slurm.sh failed:\n{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        Some(s)
    }

    pub fn run(&self, env: &Env, args: &[&str]) -> Run {
        let out = self.command(env, args).output().unwrap();
        env.finish(out)
    }

    pub fn command(&self, env: &Env, args: &[&str]) -> Command {
        let mut c = env.run_command(&[&["--executor", "slurm"], args].concat());
        c.env("SLURM_CONF", &self.conf)
            .env("URBANGS_SLURM_POLL_MS", "100");
        c
    }

    pub fn queue_empty(&self) -> bool {
        let out = Command::new("squeue")
            .args(["-h", "-o", "%i"])
            .env("SLURM_CONF", &self.conf)
            .output()
            .unwrap();
        out.status.success() && out.stdout.is_empty()
    }
}

impl Drop for Slurm {
    fn drop(&mut self) {
        let _ = Command::new(scripts().join("stop-slurm.sh"))
            .arg(self.dir.path())
            .status();
    }
}
