//! The repository's own `pipeline.yaml`, every stage, under `--executor
//! slurm` on a private single-node Slurm: the tiny city with a 2×2
//! partition and CI-sized iteration counts. Skips, loudly, when Slurm is
//! missing, unless `URBANGS_REQUIRE_SLURM=1` (CI sets it).

mod runner_common;
mod slurm_common;

use std::time::Instant;

use runner_common::{Env, jobs};
use slurm_common::Slurm;
use urbangs_artifacts::metrics::Metrics;
use urbangs_artifacts::partition_plan::Plan;

#[test]
fn full_pipeline_runs_under_slurm() {
    let Some(slurm) = Slurm::start("pipeline_slurm") else {
        return;
    };
    let yaml = std::fs::read_to_string(urbangs_tests::workspace_root().join("pipeline.yaml"))
        .expect("reading pipeline.yaml");
    let mut env = Env::new(&yaml);
    env.stage_path = Some(
        urbangs_tests::stage_bin("urbangs-partition")
            .parent()
            .expect("bin dir")
            .to_path_buf(),
    );
    let sets = [
        "synth.preset=tiny",
        "coarse.iterations=150",
        "refine.iterations=40",
        "partition.block_dim=[2,2]",
        "mesh.max_views=6",
    ];
    let args: Vec<&str> = sets.iter().flat_map(|s| ["--set", *s]).collect();
    let t = Instant::now();
    let run = slurm.run(&env, &args);
    assert_eq!(
        run.code, 0,
        "pipeline under Slurm failed:\n{}\n{}",
        run.stdout, run.stderr
    );
    eprintln!(
        "tiny city, 2×2, all stages under Slurm: {:.1}s",
        t.elapsed().as_secs_f64()
    );

    let record = run.record.clone().expect("run record");
    let all = jobs(&record);
    for stage in [
        "synth",
        "import",
        "priors",
        "coarse",
        "sagp",
        "partition",
        "merge",
        "mesh",
        "metrics",
        "report",
    ] {
        assert!(
            all.iter().any(|(label, _)| label == stage),
            "stage {stage} missing from the run record: {:?}",
            all.iter().map(|(l, _)| l).collect::<Vec<_>>()
        );
    }
    // Every job ran as a Slurm task and came back with its peak RSS.
    for (label, job) in all.iter().filter(|(_, j)| j["state"] == "executed") {
        assert!(
            job["peak_rss_kib"].as_u64().is_some_and(|k| k > 1024),
            "{label}: no peak RSS recorded under Slurm: {job}"
        );
    }

    let plan = Plan::read(&env.artifacts("partition").pop().unwrap()).unwrap();
    assert_eq!(plan.blocks.len(), 4);
    let refined = plan.blocks.iter().filter(|b| b.refine).count();
    let refine_jobs = all.iter().filter(|(l, _)| l.starts_with("refine")).count();
    assert_eq!(refine_jobs, refined, "one Slurm task per refined block");
    assert!(refined >= 2, "only {refined} blocks were refined");
    // The fan-out went to Slurm as one array job.
    let logs = env.ws().join("logs");
    let arrays = std::fs::read_dir(logs)
        .unwrap()
        .flatten()
        .flat_map(|run| {
            std::fs::read_dir(run.path())
                .into_iter()
                .flatten()
                .flatten()
        })
        .filter(|f| f.path().to_string_lossy().ends_with(".sbatch.sh"))
        .filter(|f| {
            std::fs::read_to_string(f.path())
                .unwrap()
                .contains(&format!("{}) exe=", refined - 1))
        })
        .count();
    assert_eq!(arrays, 1, "the refine fan-out was not one array job");

    let m = Metrics::read(&env.artifacts("metrics").pop().unwrap()).unwrap();
    assert!(m.psnr.is_some_and(|p| p > 8.0), "{m:?}");
    assert!(m.seams.is_some(), "metrics has no seamlessness check");

    let again = slurm.run(&env, &args);
    assert_eq!(again.code, 0, "{}", again.stderr);
    assert!(
        again.executed().is_empty(),
        "second run under Slurm re-executed {:?}",
        again.executed()
    );
}
