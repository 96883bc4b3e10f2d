//! Failures never become cache entries: missing outputs, failing stages
//! (whose work directories survive so they resume), a runner killed with
//! SIGKILL or stopped with SIGTERM, a second runner on a locked workspace,
//! and stages whose executables are not built. `urbangs status` tells a job
//! that is running from one whose runner died.

mod runner_common;

use std::process::{Child, Stdio};
use std::time::Duration;

use runner_common::{Env, sorted, wait_for_file, wait_gone};

#[test]
fn exit_0_without_a_declared_output_is_a_failure_not_a_cache_entry() {
    let env = Env::new(
        "stages:\n  a: {run: teststage, params: {skip_output: true}}\n  b: {run: teststage, inputs: {in: a}}\n",
    );
    for _ in 0..2 {
        let r = env.run(&[]);
        assert_eq!(r.code, 1, "{}", r.stderr);
        assert_eq!(r.failed(), sorted(&["a"]));
        assert_eq!(r.blocked(), sorted(&["b"]));
        let err = r.job("a")["error"].as_str().unwrap().to_owned();
        assert!(
            err.contains("declared output(s) out.txt are missing"),
            "{err}"
        );
        assert_eq!(r.job("a")["exit_code"], 0);
        assert!(env.artifacts("a").is_empty(), "{:?}", env.artifacts("a"));
        assert_eq!(r.record.as_ref().unwrap()["status"], "failed");
    }
}

#[test]
fn a_failed_stage_keeps_its_work_dir_and_resumes() {
    let env = Env::new(
        "stages:\n  a: {run: teststage, params: {fail_attempts: 2}}\n  b: {run: teststage, inputs: {in: a}}\n",
    );
    let r = env.run(&[]);
    assert_eq!(r.code, 1);
    assert_eq!(r.failed(), sorted(&["a"]));
    assert!(
        r.stdout.contains("failing on purpose: attempt 1 of 2"),
        "{}",
        r.stdout
    );
    let log = r.job("a")["log"].as_str().unwrap().to_owned();
    assert!(
        std::fs::read_to_string(log)
            .unwrap()
            .contains("attempt 1 of 2")
    );
    let key = r.job("a")["key"].as_str().unwrap().to_owned();
    let work = env.ws().join("work/a").join(&key);
    assert_eq!(std::fs::read_to_string(work.join("attempts")).unwrap(), "1");

    let r = env.run(&[]);
    r.assert_ok();
    assert_eq!(r.executed(), sorted(&["a", "b"]));
    assert_eq!(r.job("a")["key"], key.as_str());
    let art = r.job("a")["artifact"].as_str().unwrap().to_owned();
    assert_eq!(
        std::fs::read_to_string(std::path::Path::new(&art).join("attempts.txt")).unwrap(),
        "2"
    );
    assert!(!work.exists(), "the work dir is dropped once published");
    let rss = r.job("a")["peak_rss_kib"].as_u64().unwrap();
    assert!(rss > 100, "peak RSS {rss} KiB");
    assert!(r.job("a")["wall_s"].as_f64().unwrap() >= 0.0);
}

/// `urbangs status --json`'s state of a (non-fan-out) stage.
fn status_of(env: &Env, stage: &str) -> String {
    let s = env.sub("status", &["--json"]);
    s.assert_ok();
    let rows: serde_json::Value = serde_json::from_str(&s.stdout).unwrap();
    rows.as_array()
        .unwrap()
        .iter()
        .find(|r| r["stage"] == stage)
        .unwrap_or_else(|| panic!("no row for {stage}: {rows}"))["state"]
        .as_str()
        .unwrap()
        .to_owned()
}

#[test]
fn a_workspace_that_is_a_file_is_a_usage_error_not_a_lock() {
    let env = Env::new("stages:\n  a: {run: teststage}\n");
    let file = env.path("not-a-dir");
    std::fs::write(&file, "user data").unwrap();
    let out = env
        .command()
        .arg("run")
        .arg(env.pipeline())
        .arg("--workspace")
        .arg(&file)
        .output()
        .unwrap();
    let r = env.finish(out);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(
        r.stderr.contains("is a file, not a directory"),
        "{}",
        r.stderr
    );
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "user data");
}

const SLOW: &str = "stages:\n  a: {run: teststage, params: {started: '@/started', wait_for: '@/release', sleep_ms: 100}}\n  b: {run: teststage, inputs: {in: a}}\n";

/// Starts the runner on [`SLOW`] and waits until its stage is running:
/// the runner process and the stage's pid. `output` makes the runner's
/// stdout and stderr.
fn start_slow_stage(env: &Env, output: fn() -> Stdio) -> (Child, i32) {
    let child = env
        .run_command(&[])
        .stdout(output())
        .stderr(output())
        .spawn()
        .unwrap();
    wait_for_file(&env.path("started"), Duration::from_secs(30));
    let stage_pid = std::fs::read_to_string(env.path("started"))
        .unwrap()
        .parse()
        .unwrap();
    (child, stage_pid)
}

#[test]
fn kill_9_of_the_runner_mid_stage_then_rerun_completes() {
    let env = Env::new(SLOW);
    let (mut child, stage_pid) = start_slow_stage(&env, Stdio::null);
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    assert!(
        wait_gone(stage_pid, Duration::from_secs(10)),
        "the stage process outlived its runner"
    );
    // The record still says "running"; nobody holds the lock any more.
    assert_eq!(status_of(&env, "a"), "interrupted");
    // A killed runner can leave a half-written record temporary behind.
    let stray = env.ws().join("runs/20260101T000000Z000-1.json.tmp");
    std::fs::write(&stray, "").unwrap();
    assert!(env.artifacts("a").iter().all(|p| {
        p.file_name()
            .unwrap()
            .to_string_lossy()
            .starts_with(".partial-")
    }));

    std::fs::write(env.path("release"), "go").unwrap();
    let r = env.run(&[]);
    r.assert_ok();
    assert_eq!(r.executed(), sorted(&["a", "b"]));
    assert!(
        r.stdout.contains("removed 1 unfinished output"),
        "{}",
        r.stdout
    );
    assert_eq!(env.artifacts("a").len(), 1, "{:?}", env.artifacts("a"));
    assert!(env.partials().is_empty(), "{:?}", env.partials());
    assert!(!stray.exists(), "the stray record temporary was left");
    // The killed attempt's work dir was reused: this is attempt 2.
    assert!(env.output_of("b").contains("value=x"));
    let art = r.job("a")["artifact"].as_str().unwrap().to_owned();
    assert_eq!(
        std::fs::read_to_string(std::path::Path::new(&art).join("attempts.txt")).unwrap(),
        "2"
    );
}

#[test]
fn sigterm_stops_the_stage_and_publishes_nothing() {
    let env = Env::new(SLOW);
    let (child, stage_pid) = start_slow_stage(&env, Stdio::piped);
    // SAFETY: signalling our own child.
    unsafe {
        libc::kill(child.id() as i32, libc::SIGTERM);
    }
    let r = env.finish(child.wait_with_output().unwrap());
    assert_eq!(r.code, 130, "{}\n{}", r.stdout, r.stderr);
    assert!(wait_gone(stage_pid, Duration::from_secs(5)));
    assert_eq!(r.record.as_ref().unwrap()["status"], "interrupted");
    assert_eq!(r.job("a")["error"], "interrupted");
    assert_eq!(r.job("a")["state"], "interrupted");
    assert!(env.artifacts("a").is_empty(), "{:?}", env.artifacts("a"));
    assert_eq!(status_of(&env, "a"), "interrupted");

    std::fs::write(env.path("release"), "go").unwrap();
    let r = env.run(&[]);
    assert_eq!(r.assert_ok().executed(), sorted(&["a", "b"]));
}

#[test]
fn a_second_run_on_a_locked_workspace_fails_naming_the_holder() {
    let env = Env::new(SLOW);
    let (first, _) = start_slow_stage(&env, Stdio::piped);
    assert_eq!(status_of(&env, "a"), "running");
    let second = env.run(&[]);
    assert_eq!(second.code, 3, "{}", second.stderr);
    assert!(
        second.stderr.contains(&format!(
            "is locked by another urbangs run (pid {})",
            first.id()
        )),
        "{}",
        second.stderr
    );
    std::fs::write(env.path("release"), "go").unwrap();
    let r = env.finish(first.wait_with_output().unwrap());
    assert_eq!(r.assert_ok().executed(), sorted(&["a", "b"]));
}

#[test]
fn a_missing_executable_fails_when_reached_and_the_rest_runs() {
    let env = Env::new(
        "stages:\n  a: {run: teststage}\n  b: {run: nosuchstage, inputs: {x: a}}\n  c: {run: teststage, inputs: {in: b}}\n  d: {run: teststage, params: {value: D}}\n",
    );
    let r = env.run(&[]);
    assert_eq!(r.code, 1);
    assert_eq!(r.executed(), sorted(&["a", "d"]));
    assert_eq!(r.failed(), sorted(&["b"]));
    assert_eq!(r.blocked(), sorted(&["c"]));
    let err = r.job("b")["error"].as_str().unwrap().to_owned();
    assert!(
        err.starts_with("stage 'b': executable urbangs-nosuchstage not found")
            && err.contains("build it with `cargo build"),
        "{err}"
    );
    // `--until a` never reaches it.
    let r = env.run(&["--until", "a"]);
    assert_eq!(r.assert_ok().cached(), sorted(&["a"]));
}
