//! The repository's own `pipeline.yaml` trained on the wgpu engine
//! (`--set engine.backend=wgpu`; lavapipe in CI): coarse training and the
//! fanned-out block refinement run through the runner on the tiny city with
//! a 2×2 partition and CI-sized iteration counts, up to the merge, on the
//! device-resident engine (whose steady-state steps must move at most
//! 4 KiB across the bus, `train_stats.json` says). Skips,
//! loudly, without a wgpu adapter unless `URBANGS_REQUIRE_ADAPTER=1`.

mod runner_common;

use runner_common::{Env, jobs};

#[test]
fn default_pipeline_trains_on_the_wgpu_engine() {
    if urbangs_wgpu::test_device().is_none() {
        return;
    }
    let yaml = std::fs::read_to_string(urbangs_tests::workspace_root().join("pipeline.yaml"))
        .expect("reading pipeline.yaml");
    let mut env = Env::new(&yaml);
    env.stage_path = Some(
        urbangs_tests::stage_bin("urbangs-train")
            .parent()
            .expect("bin dir")
            .to_path_buf(),
    );
    let sets = [
        "engine.backend=wgpu",
        "synth.preset=tiny",
        "coarse.iterations=30",
        "refine.iterations=10",
        "partition.block_dim=[2,2]",
    ];
    let mut args: Vec<&str> = sets.iter().flat_map(|s| ["--set", *s]).collect();
    args.extend(["--until", "merge"]);
    let run = env.run(&args);
    assert_eq!(
        run.code, 0,
        "pipeline on wgpu failed:\n{}\n{}",
        run.stdout, run.stderr
    );

    let record = run.record.clone().expect("run record");
    let trained: Vec<String> = jobs(&record)
        .into_iter()
        .map(|(label, _)| label)
        .filter(|l| l == "coarse" || l.starts_with("refine"))
        .collect();
    assert!(
        trained.len() >= 2,
        "coarse and at least one refine job expected: {trained:?}"
    );
    // Every trained model says which engine produced it.
    for stage in ["coarse", "refine"] {
        let dirs = env.artifacts(stage);
        assert!(!dirs.is_empty(), "no {stage} artifact");
        for dir in dirs {
            let info: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(dir.join("model.json")).unwrap())
                    .unwrap();
            let engine = info["info"]["engine"].as_str().unwrap_or_default();
            assert!(
                engine.starts_with("wgpu"),
                "{}: trained on `{engine}`, not wgpu: {info}",
                dir.display()
            );
        }
    }
    // The device-resident engine's steady-state steps move a few scalars.
    for dir in env.artifacts("coarse") {
        let stats: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("train_stats.json")).unwrap())
                .unwrap();
        let bytes = stats["device_transfer_bytes_per_step"]
            .as_f64()
            .unwrap_or_else(|| panic!("{}: no transfer count: {stats}", dir.display()));
        assert!(
            bytes > 0.0 && bytes <= 4096.0,
            "{}: {bytes} bytes per steady-state step",
            dir.display()
        );
    }
    assert!(!env.artifacts("merge").is_empty(), "no merged model");
}
