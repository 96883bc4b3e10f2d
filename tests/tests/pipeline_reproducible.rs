//! The repository's own `pipeline.yaml`, end to end:
//!
//! * on the tiny city, run twice in two separate workspaces, every artifact
//!   of every stage has the same content hash (timings, peak memory, the
//!   dataset's location and the run a report belongs to live in volatile
//!   files outside the hash), so an identical rerun elsewhere reruns nothing
//!   downstream for nothing;
//! * on the real lund_door COLMAP scene, which has no monocular priors, the
//!   documented command runs to the report: the priors stage says there are
//!   none, training runs the self-supervised geometry terms, and the report
//!   says so.

mod runner_common;

use std::collections::BTreeMap;
use std::path::Path;

use runner_common::{Env, Run, jobs};
use urbangs_artifacts::manifest::Manifest;

fn repo_pipeline() -> Env {
    let yaml = std::fs::read_to_string(urbangs_tests::workspace_root().join("pipeline.yaml"))
        .expect("reading pipeline.yaml");
    let mut env = Env::new(&yaml);
    env.stage_path = Some(
        urbangs_tests::stage_bin("urbangs-report")
            .parent()
            .expect("bin dir")
            .to_path_buf(),
    );
    env
}

fn run_with(env: &Env, sets: &[&str]) -> Run {
    let args: Vec<&str> = sets.iter().flat_map(|s| ["--set", *s]).collect();
    let run = env.run(&args);
    assert_eq!(
        run.code, 0,
        "pipeline failed:\n{}\n{}",
        run.stdout, run.stderr
    );
    run
}

/// `job label → (content hash, volatile files)` of every artifact the run used.
fn content_hashes(run: &Run) -> BTreeMap<String, (String, Vec<String>)> {
    jobs(run.record.as_ref().expect("a run record"))
        .into_iter()
        .map(|(label, job)| {
            let dir = job["artifact"].as_str().expect("every job published");
            let m = Manifest::read(Path::new(dir)).unwrap();
            let volatile = m
                .files
                .iter()
                .filter(|f| f.volatile)
                .map(|f| f.path.clone())
                .collect();
            (label, (m.content_hash, volatile))
        })
        .collect()
}

#[test]
fn identical_runs_in_two_workspaces_publish_identical_artifacts() {
    let sets = [
        "synth.preset=tiny",
        "coarse.iterations=80",
        "refine.iterations=20",
    ];
    let first = repo_pipeline();
    let second = repo_pipeline();
    let a = content_hashes(&run_with(&first, &sets));
    let b = content_hashes(&run_with(&second, &sets));
    assert!(a.len() >= 11, "{a:?}");
    let differ: Vec<&String> = a.keys().filter(|k| a.get(*k) != b.get(*k)).collect();
    assert!(differ.is_empty(), "content hashes differ for {differ:?}");
    // The volatile files are exactly the run-dependent ones.
    let volatile = |label: &str| a[label].1.clone();
    assert_eq!(volatile("coarse"), ["timings.json"]);
    assert_eq!(volatile("sagp"), ["timings.json"]);
    assert_eq!(volatile("mesh"), ["timings.json"]);
    assert_eq!(volatile("import"), ["source.json"]);
    assert_eq!(volatile("report"), ["report.html"]);
    assert!(volatile("metrics").is_empty() && volatile("merge").is_empty());
}

#[test]
fn the_documented_colmap_command_runs_to_the_report_without_priors() {
    let env = repo_pipeline();
    let dataset = urbangs_tests::shared_data().join("lund_door");
    let dataset = format!("dataset.path={}", dataset.display());
    let run = run_with(
        &env,
        &[
            &dataset,
            "dataset.kind=colmap",
            "import.resolution=8",
            "coarse.iterations=60",
            "refine.iterations=20",
        ],
    );
    let record = run.record.clone().unwrap();
    let labels: Vec<String> = jobs(&record).into_iter().map(|(l, _)| l).collect();
    for stage in [
        "import", "priors", "coarse", "merge", "mesh", "metrics", "report",
    ] {
        assert!(
            labels.iter().any(|l| l == stage),
            "{stage} did not run: {labels:?}"
        );
    }
    let priors = env.artifacts("priors").pop().unwrap();
    let alignment: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(priors.join("alignment.json")).unwrap())
            .unwrap();
    assert!(
        alignment["absent"]
            .as_str()
            .is_some_and(|s| s.contains("no prior maps")),
        "{alignment}"
    );
    let coarse_log = std::fs::read_to_string(run.job("coarse")["log"].as_str().unwrap()).unwrap();
    assert!(coarse_log.contains("L_dn(self)"), "{coarse_log}");
    let report = env.artifacts("report").pop().unwrap();
    let html = std::fs::read_to_string(report.join("report.html")).unwrap();
    assert!(
        html.contains("id=\"geometry-supervision\">Geometry terms: self-supervised"),
        "the report does not say the geometry ran self-supervised"
    );
}
