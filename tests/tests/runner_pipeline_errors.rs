//! Bad pipelines and command lines get their own message and exit code 2,
//! never a panic; the default pipeline.yaml is well formed and `dag` draws
//! all of it even while stage executables are missing.

mod runner_common;

use runner_common::Env;
use urbangs_runner::pipeline::{Override, Pipeline, Source};

fn expect_error(yaml: &str, args: &[&str], needle: &str) {
    let env = Env::new(yaml);
    let r = env.run(args);
    assert_eq!(
        r.code, 2,
        "{yaml}\nstdout: {}\nstderr: {}",
        r.stdout, r.stderr
    );
    assert!(
        r.stderr.contains(needle),
        "{yaml}\nwant: {needle}\ngot: {}",
        r.stderr
    );
    assert!(r.record.is_none(), "no run record for a rejected pipeline");
}

#[test]
fn malformed_yaml_reports_line_and_column() {
    expect_error("stages:\n  a: {run: teststage\n", &[], "line 3 column 1");
    expect_error(
        "stages:\n  a:\n    run: teststage\n   params: {}\n",
        &[],
        "line 4 column 4",
    );
    expect_error(
        "stages:\n  a: {run: teststage, inptus: {}}\n",
        &[],
        "unknown field `inptus`",
    );
    expect_error(
        "stages: [a, b]\n",
        &[],
        "a mapping from stage id to stage definition",
    );
    expect_error(
        "stages:\n  a: {run: teststage, resources: {mem: 3X}}\n",
        &[],
        "unknown unit 'X'",
    );
}

#[test]
fn unknown_stage_references_and_cycles() {
    expect_error(
        "stages:\n  a: {run: teststage, inputs: {in: nope}}\n",
        &[],
        "stage 'a' input 'in' refers to stage 'nope', which is not defined (stages: a; or $dataset)",
    );
    expect_error(
        "stages:\n  a: {run: teststage, foreach: nope.blocks}\n",
        &[],
        "foreach refers to stage 'nope'",
    );
    expect_error(
        "stages:\n  a: {run: teststage, inputs: {in: c}}\n  b: {run: teststage, inputs: {in: a}}\n  c: {run: teststage, inputs: {in: b}}\n",
        &[],
        "the stages form a cycle: a → b → c → a",
    );
    expect_error(
        "stages:\n  a: {run: teststage, inputs: {in: a}}\n",
        &[],
        "cycle: a → a",
    );
    expect_error(
        "stages:\n  a: {run: teststage, inputs: {in: $dataset}}\n",
        &[],
        "sets neither `path` nor `from`",
    );
    expect_error(
        "stages:\n  a: {run: teststage}\n",
        &["--until", "zz"],
        "unknown stage 'zz' (stages: a)",
    );
}

#[test]
fn unknown_params_inputs_and_overrides() {
    expect_error(
        "stages:\n  a: {run: teststage, params: {valeu: 1}}\n",
        &[],
        "stage 'a' (urbangs-teststage) has no parameter 'valeu'; it accepts: blocks, fail_attempts, fail_if, metrics_json, skip_output, sleep_ms, started, value, wait_for",
    );
    expect_error(
        "stages:\n  a: {run: teststage, params: {sleep_ms: soon}}\n",
        &[],
        "param 'sleep_ms' is a string, but its default (0) is a number",
    );
    expect_error(
        "stages:\n  a: {run: teststage}\n  b: {run: teststage, inputs: {model: a}}\n",
        &[],
        "stage 'b' (urbangs-teststage) has no input 'model'; it takes: in, in2, dataset",
    );
    expect_error(
        "stages:\n  a: {run: teststage}\n",
        &["--set", "zz.value=1"],
        "'zz' is neither a stage (a), nor `dataset`, nor a global params section",
    );
    expect_error(
        "stages:\n  a: {run: teststage}\n",
        &["--set", "a.value"],
        "expected KEY=VALUE",
    );
    expect_error(
        "stages:\n  a: {run: teststage}\n",
        &["--set", "a.value=[1"],
        "the value is not valid YAML",
    );
    expect_error(
        "stages:\n  a: {run: teststage, params: {value: '${nope.x}'}}\n",
        &[],
        "${nope.x} is not defined",
    );
}

#[test]
fn bad_values_are_refused_up_front_naming_the_key() {
    // The stage itself judges the value (`--check-params`) before anything
    // runs, and its message names the parameter.
    expect_error(
        "stages:\n  a: {run: teststage}\n",
        &["--set", "a.sleep_ms=-5"],
        "parameter 'sleep_ms' = -5: invalid value: integer `-5`, expected u64",
    );
    expect_error(
        "stages:\n  a: {run: teststage}\n",
        &["--set", "a.sleep_ms=.nan"],
        "a.sleep_ms = .nan is not a finite number",
    );
    expect_error(
        "stages:\n  a: {run: teststage, params: {sleep_ms: .inf}}\n",
        &[],
        "stages.a.params.sleep_ms = .inf is not a finite number",
    );
}

#[test]
fn a_dry_run_that_finds_an_unusable_dataset_exits_2() {
    let env = Env::new(
        "dataset: {path: '@/no-such-dataset'}\nstages:\n  a: {run: teststage, inputs: {dataset: $dataset}}\n",
    );
    let r = env.run(&["--dry-run"]);
    assert_eq!(r.code, 2, "{}\n{}", r.stdout, r.stderr);
    assert!(r.stdout.contains("error"), "{}", r.stdout);
    assert!(
        r.stderr.contains("cannot run as configured"),
        "{}",
        r.stderr
    );
    assert!(r.record.is_none());
}

#[test]
fn missing_pipeline_file_and_bad_flags() {
    let env = Env::new("stages:\n  a: {run: teststage}\n");
    std::fs::remove_file(env.pipeline()).unwrap();
    let r = env.run(&[]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("cannot read pipeline"), "{}", r.stderr);
    let r = env.finish(
        env.command()
            .args(["run", "--jobs", "many"])
            .output()
            .unwrap(),
    );
    assert_eq!(r.code, 2);
    let r = env.finish(env.command().args(["frobnicate"]).output().unwrap());
    assert_eq!(r.code, 2);
    assert!(
        r.stderr.contains("no executable urbangs-frobnicate"),
        "{}",
        r.stderr
    );
}

#[test]
fn stages_dispatch_git_style() {
    let env = Env::new("stages:\n  a: {run: teststage}\n");
    let out = env
        .command()
        .args(["teststage", "--describe"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let d: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(d["outputs"], serde_json::json!(["out.txt"]));
    assert_eq!(d["params"]["value"], "x");
    // Exit codes pass through.
    let out = env
        .command()
        .args(["teststage", "--bogus"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}

const STAGES: [&str; 12] = [
    "synth",
    "sfm",
    "import",
    "priors",
    "coarse",
    "sagp",
    "partition",
    "refine",
    "merge",
    "mesh",
    "metrics",
    "report",
];

#[test]
fn default_pipeline_is_the_whole_urbangs_pipeline() {
    let path = urbangs_tests::workspace_root().join("pipeline.yaml");
    let p = Pipeline::load(&path, &[]).unwrap();
    let ids: Vec<&str> = p.order.iter().map(|&i| p.stages[i].id.as_str()).collect();
    assert_eq!(ids, STAGES);
    let synth = &p.stages[p.stage_index("synth").unwrap()];
    assert_eq!(synth.params["preset"], "small");
    assert_eq!(synth.params["seed"], 0);
    let refine = &p.stages[p.stage_index("refine").unwrap()];
    assert_eq!(refine.def.foreach.as_deref(), Some("partition.blocks"));
    assert_eq!(refine.params["mode"], "refine");
    let import = &p.stages[p.stage_index("import").unwrap()];
    assert_eq!(import.params["kind"], "mill19");

    let set = |s: &str| Override::parse(s).unwrap();
    let p = Pipeline::load(&path, &[set("synth.preset=tiny")]).unwrap();
    assert_eq!(
        p.stages[p.stage_index("synth").unwrap()].params["preset"],
        "tiny"
    );
    // A real dataset: synth is skipped, import reads the directory.
    let p = Pipeline::load(
        &path,
        &[set("dataset.path=/data/x"), set("dataset.kind=colmap")],
    )
    .unwrap();
    assert!(p.is_skipped(p.stage_index("synth").unwrap()));
    assert!(!p.needed(None)[p.stage_index("synth").unwrap()]);
    assert_eq!(
        p.stages[p.stage_index("import").unwrap()].params["kind"],
        "colmap"
    );
    let sfm = p.stage_index("sfm").unwrap();
    assert!(p.is_skipped(sfm));
    let report = &p.stages[p.stage_index("report").unwrap()];
    assert!(!report.inputs.contains_key("sfm"));
    // A folder of photos: sfm reads it, import reads sfm's COLMAP dataset.
    let p = Pipeline::load(
        &path,
        &[set("dataset.path=/data/photos"), set("dataset.kind=images")],
    )
    .unwrap();
    let sfm = p.stage_index("sfm").unwrap();
    let import = &p.stages[p.stage_index("import").unwrap()];
    assert_eq!(import.params["kind"], "colmap");
    assert_eq!(import.inputs["dataset"], Source::Stage(sfm));
    assert_eq!(
        p.stages[sfm].inputs["images"],
        Source::External("/data/photos".into())
    );
    assert!(p.is_skipped(p.stage_index("synth").unwrap()));
    assert!(p.needed(None)[sfm]);

    for format in ["mermaid", "dot"] {
        let env = Env::new("");
        let out = env
            .command()
            .args(["dag"])
            .arg(&path)
            .args(["--format", format])
            .output()
            .unwrap();
        urbangs_tests::assert_ok(format!("urbangs dag --format {format}"), &out);
        let text = String::from_utf8_lossy(&out.stdout);
        for s in STAGES {
            assert!(
                text.contains(&format!("{s}\\n")) || text.contains(&format!("{s}<br/>")),
                "{format}: {s}\n{text}"
            );
        }
        assert!(text.contains("× partition.blocks"), "{text}");
        let edge = if format == "dot" {
            "\"refine\" -> \"merge\""
        } else {
            "refine -->|blocks| merge"
        };
        assert!(text.contains(edge), "{text}");
    }
}
