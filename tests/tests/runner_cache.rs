//! Cache semantics of `urbangs run`: what reruns after a change, and
//! nothing else.

mod runner_common;

use runner_common::{Env, TESTSTAGE, sorted};

const CHAIN: &str = "
params:
  g: {v: 1}
stages:
  a: {run: teststage, params: {value: A}}
  b: {run: teststage, inputs: {in: a}, params: {value: B}}
  c: {run: teststage, inputs: {in: b}}
  d: {run: teststage, params: {value: 'd-${g.v}'}}
";

#[test]
fn second_run_executes_nothing_and_set_reruns_only_descendants() {
    let env = Env::new(CHAIN);
    let r = env.run(&[]);
    r.assert_ok();
    assert_eq!(r.executed(), sorted(&["a", "b", "c", "d"]));
    assert_eq!(r.record.as_ref().unwrap()["status"], "ok");

    let r = env.run(&[]);
    r.assert_ok();
    assert!(r.executed().is_empty(), "{:?}", r.executed());
    assert_eq!(r.cached(), sorted(&["a", "b", "c", "d"]));

    let r = env.run(&["--set", "b.value=B2"]);
    r.assert_ok();
    assert_eq!(r.executed(), sorted(&["b", "c"]));
    assert_eq!(r.cached(), sorted(&["a", "d"]));
    assert!(
        env.output_of("c").contains("value=B2"),
        "{}",
        env.output_of("c")
    );

    // The old artifacts are still keyed: going back costs nothing.
    let r = env.run(&[]);
    r.assert_ok();
    assert!(r.executed().is_empty(), "{:?}", r.executed());
    assert!(
        env.output_of("c").contains("value=B;"),
        "{}",
        env.output_of("c")
    );

    // A global section reaches only the stages that reference it.
    let r = env.run(&["--set", "g.v=2"]);
    r.assert_ok();
    assert_eq!(r.executed(), sorted(&["d"]));
    assert!(env.output_of("d").contains("value=d-2"));
}

#[test]
fn a_param_spelled_differently_but_equal_keeps_the_cache() {
    // `sleep_ms` defaults to 0: setting it to 0 explicitly is the same job.
    let env = Env::new("stages:\n  a: {run: teststage}\n");
    env.run(&[]).assert_ok();
    let r = env.run(&["--set", "a.sleep_ms=0"]);
    r.assert_ok();
    assert!(r.executed().is_empty());
}

#[test]
fn changing_an_input_file_reruns_and_touching_it_does_not() {
    let env = Env::new(
        "dataset: {path: '@/data'}\nstages:\n  a: {run: teststage, inputs: {dataset: $dataset}}\n  b: {run: teststage, inputs: {in: a}}\n",
    );
    std::fs::create_dir(env.path("data")).unwrap();
    std::fs::write(env.path("data/f.txt"), "one").unwrap();
    let r = env.run(&[]);
    r.assert_ok();
    assert_eq!(r.executed(), sorted(&["a", "b"]));
    assert!(env.output_of("b").contains("f.txt=one"));

    // Same bytes, new mtime: content hashing keeps the cache.
    std::fs::write(env.path("data/f.txt"), "one").unwrap();
    let r = env.run(&[]);
    assert!(r.assert_ok().executed().is_empty(), "{:?}", r.executed());

    std::fs::write(env.path("data/f.txt"), "two").unwrap();
    let r = env.run(&[]);
    r.assert_ok();
    assert_eq!(r.executed(), sorted(&["a", "b"]));
    assert!(env.output_of("b").contains("f.txt=two"));
}

#[test]
fn rebuilding_a_stage_binary_invalidates_its_key() {
    let mut env =
        Env::new("stages:\n  a: {run: teststage}\n  b: {run: teststage, inputs: {in: a}}\n");
    let bin = env.path("bin");
    std::fs::create_dir(&bin).unwrap();
    let exe = bin.join("urbangs-teststage");
    std::fs::copy(TESTSTAGE, &exe).unwrap();
    env.stage_path = Some(bin.clone());
    assert_eq!(env.run(&[]).assert_ok().executed().len(), 2);
    assert!(env.run(&[]).assert_ok().executed().is_empty());

    // A "rebuilt" binary: different bytes, same behaviour.
    let mut bytes = std::fs::read(&exe).unwrap();
    bytes.extend_from_slice(b"rebuilt");
    std::fs::write(&exe, bytes).unwrap();
    let r = env.run(&[]);
    r.assert_ok();
    assert_eq!(r.executed(), sorted(&["a", "b"]));
}

#[test]
fn until_force_and_from() {
    let env = Env::new(CHAIN);
    let r = env.run(&["--until", "b"]);
    r.assert_ok();
    assert_eq!(r.executed(), sorted(&["a", "b"]));

    let r = env.run(&[]);
    assert_eq!(r.assert_ok().executed(), sorted(&["c", "d"]));

    // --force reruns the stage; its output is identical, so c stays cached.
    let r = env.run(&["--force", "b"]);
    r.assert_ok();
    assert_eq!(r.executed(), sorted(&["b"]));
    assert_eq!(env.artifacts("b").len(), 1);

    let r = env.run(&["--from", "b"]);
    assert_eq!(r.assert_ok().executed(), sorted(&["b", "c"]));
}

#[test]
fn dry_run_runs_nothing_and_status_reports_states() {
    let env = Env::new(CHAIN);
    let r = env.run(&["--dry-run"]);
    r.assert_ok();
    assert!(r.record.is_none(), "a dry run writes no record");
    assert!(r.stdout.contains("dry run: 4"), "{}", r.stdout);

    env.run(&["--until", "b"]).assert_ok();
    let s = env.sub("status", &["--json"]);
    s.assert_ok();
    let rows: serde_json::Value = serde_json::from_str(&s.stdout).unwrap();
    let state = |stage: &str| {
        rows.as_array()
            .unwrap()
            .iter()
            .find(|r| r["stage"] == stage)
            .unwrap()["state"]
            .as_str()
            .unwrap()
            .to_owned()
    };
    assert_eq!(state("a"), "cached");
    assert_eq!(state("b"), "cached");
    assert_eq!(state("c"), "missing");

    // b's params change: its older artifact makes it stale.
    let s = env.sub("status", &["--json", "--set", "b.value=other"]);
    let rows: serde_json::Value = serde_json::from_str(&s.stdout).unwrap();
    let b = rows
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["stage"] == "b")
        .unwrap();
    assert_eq!(b["state"], "stale");
    let text = env.sub("status", &[]);
    assert!(
        text.assert_ok().stdout.contains("cached"),
        "{}",
        text.stdout
    );

    let r = env.run(&["--dry-run", "--set", "b.value=other"]);
    assert!(r.stdout.contains("dry run: 3"), "{}", r.stdout);
}

#[test]
fn gc_keeps_what_the_latest_run_used() {
    let env = Env::new(CHAIN);
    env.run(&[]).assert_ok();
    env.run(&["--set", "b.value=B2"]).assert_ok();
    assert_eq!(env.artifacts("b").len(), 2);
    let mut c = env.command();
    let out = c
        .args(["gc", "--workspace"])
        .arg(env.ws())
        .output()
        .unwrap();
    urbangs_tests::assert_ok("urbangs gc", &out);
    assert_eq!(env.artifacts("b").len(), 1);
    assert_eq!(env.artifacts("c").len(), 1);
    assert_eq!(env.artifacts("a").len(), 1);
    let r = env.run(&["--set", "b.value=B2"]);
    assert!(r.assert_ok().executed().is_empty());
}

/// Flips one byte of `path` in place, keeping its size; with `keep_mtime`
/// also its modification time (what the runner's cheap check looks at).
fn flip_byte(path: &std::path::Path, keep_mtime: bool) {
    let before = std::fs::metadata(path).unwrap().modified().unwrap();
    let mut bytes = std::fs::read(path).unwrap();
    bytes[0] ^= 0x20;
    std::fs::write(path, &bytes).unwrap();
    if keep_mtime {
        let f = std::fs::File::options().write(true).open(path).unwrap();
        f.set_modified(before).unwrap();
    }
}

#[test]
fn a_published_file_changed_after_the_fact_is_an_error_not_a_cache_hit() {
    let env = Env::new(CHAIN);
    env.run(&[]).assert_ok();
    let a = env.artifacts("a").pop().unwrap();
    flip_byte(&a.join("out.txt"), false);

    // The runner sees the file is newer than the manifest, re-hashes it and
    // refuses, naming the file and the way out; nothing downstream runs.
    let r = env.run(&[]);
    assert_eq!(r.code, 1, "{}\n{}", r.stdout, r.stderr);
    assert_eq!(r.failed(), sorted(&["a"]));
    assert!(r.executed().is_empty(), "{:?}", r.executed());
    let msg = r.job("a")["error"].as_str().unwrap().to_owned();
    assert!(
        msg.contains("'out.txt'") && msg.contains("--force a"),
        "{msg}"
    );
    assert_eq!(env.sub("status", &[]).code, 0);

    // Forcing the producer recomputes the same content: downstream stays.
    let r = env.run(&["--force", "a"]);
    r.assert_ok();
    assert_eq!(r.executed(), sorted(&["a"]));
    assert_eq!(r.cached(), sorted(&["b", "c", "d"]));
}

#[test]
fn a_stage_refuses_an_input_whose_bytes_no_longer_match_its_manifest() {
    let env = Env::new(CHAIN);
    env.run(&[]).assert_ok();
    // Same size and mtime: only the stage's own re-hash can tell.
    let a = env.artifacts("a").pop().unwrap();
    flip_byte(&a.join("out.txt"), true);
    let r = env.run(&["--force", "b"]);
    assert_eq!(r.code, 1, "{}\n{}", r.stdout, r.stderr);
    assert_eq!(r.failed(), sorted(&["b"]));
    let log = std::fs::read_to_string(r.job("b")["log"].as_str().unwrap()).unwrap();
    assert!(
        log.contains("input 'in'")
            && log.contains("out.txt")
            && log.contains("blake3")
            && log.contains("urbangs run --force a"),
        "{log}"
    );
}
