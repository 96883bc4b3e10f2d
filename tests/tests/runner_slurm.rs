//! `--executor slurm` against a real single-node Slurm started by
//! `tests/slurm/start-slurm.sh` (Debian `slurm-wlm` + `munge`). Skips, loudly,
//! when the Slurm binaries are missing, unless `URBANGS_REQUIRE_SLURM=1`.

mod runner_common;
mod slurm_common;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use runner_common::{Env, sorted};
use slurm_common::Slurm;

const FAN: &str = "
stages:
  p: {run: teststage, params: {blocks: 3}}
  r:
    run: teststage
    foreach: p.blocks
    inputs: {in: p}
    params: {value: R, fail_if: '@/fail-{item}'}
    resources: {gpus: 1}
    slurm: {time: '5', extra_args: [--comment=urbangs-test]}
  m: {run: teststage, inputs: {in: r}}
";

/// One Slurm for all cases: starting it is the slow part.
#[test]
fn slurm_executor() {
    let Some(slurm) = Slurm::start("runner_slurm") else {
        return;
    };

    // Fan-out of 3 as one array; block 1 fails; the rerun resubmits it alone.
    let t = Instant::now();
    let env = Env::new(FAN);
    std::fs::write(env.path("fail-1"), "").unwrap();
    let r = slurm.run(&env, &[]);
    assert_eq!(r.code, 1, "{}\n{}", r.stdout, r.stderr);
    assert_eq!(r.executed(), sorted(&["p", "r[0]", "r[2]"]));
    assert_eq!(r.failed(), sorted(&["r[1]"]));
    assert_eq!(r.blocked(), sorted(&["m"]));
    assert_eq!(
        r.job("r[0]")["device"].as_u64(),
        Some(0),
        "{:?}",
        r.job("r[0]")
    );
    // Peak RSS comes back from the task (urbangs __slurm-task + wait4).
    for block in ["r[0]", "r[2]"] {
        assert!(
            r.job(block)["peak_rss_kib"].as_u64().is_some_and(|k| k > 0),
            "no peak RSS for {block}: {:?}",
            r.job(block)
        );
    }
    let logs = env.ws().join("logs");
    let scripts: Vec<String> = walk(&logs)
        .into_iter()
        .filter(|p| p.to_string_lossy().ends_with(".sbatch.sh"))
        .map(|p| std::fs::read_to_string(p).unwrap())
        .collect();
    assert!(
        scripts.iter().any(|s| s.contains("2) exe=")),
        "the fan-out was not one array job: {scripts:?}"
    );
    std::fs::remove_file(env.path("fail-1")).unwrap();
    let r = slurm.run(&env, &[]);
    r.assert_ok();
    assert_eq!(r.executed(), sorted(&["m", "r[1]"]));
    assert_eq!(r.cached(), sorted(&["p", "r[0]", "r[2]"]));
    assert!(env.output_of("m").contains("in[3]:"));
    eprintln!(
        "fan-out + rerun under Slurm: {:.1}s",
        t.elapsed().as_secs_f64()
    );

    // Slurm's own refusal reaches the user verbatim.
    let bad = Env::new(&FAN.replace("time: '5'", "partition: nosuchpart"));
    let r = slurm.run(&bad, &[]);
    assert_eq!(r.code, 1);
    let all = format!("{}{}", r.stdout, r.stderr);
    assert!(
        all.contains("invalid partition specified: nosuchpart"),
        "{all}"
    );
    let bad = Env::new(&FAN.replace("time: '5'", "gres: 'gpu:4'"));
    let r = slurm.run(&bad, &[]);
    assert_eq!(r.code, 1);
    let all = format!("{}{}", r.stdout, r.stderr);
    assert!(
        all.contains("Requested node configuration is not available"),
        "{all}"
    );

    // Ctrl-C cancels the submitted jobs with scancel.
    let slow = Env::new(&FAN.replace("value: R,", "value: R, sleep_ms: 60000,"));
    let mut child = slurm.command(&slow, &[]).spawn().unwrap();
    let t = Instant::now();
    while !walk(&slow.ws().join("logs")).iter().any(|p| {
        p.to_string_lossy().ends_with(".events.jsonl") && p.to_string_lossy().contains("/r.")
    }) {
        if t.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            panic!("blocks never started");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    // SAFETY: plain syscall on our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130));
    let t = Instant::now();
    while !slurm.queue_empty() {
        assert!(
            t.elapsed() < Duration::from_secs(10),
            "jobs left in the queue after Ctrl-C"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}
