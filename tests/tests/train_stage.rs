//! `urbangs-train` as the pipeline runs it, on the tiny synthetic city
//! (synth → colmap-import → train, prior-free, sky on): outputs,
//! statistics, and runs interrupted at chosen iterations that, rerun, resume
//! from their work-directory checkpoint and end with the same model bytes as
//! an uninterrupted run.
//!
//! The interruptions are `URBANGS_TRAIN_ABORT_AT=N` (the stage aborts right
//! after iteration N, like a kill there), so the points are exact and the
//! test is deterministic. With densification every 5 iterations, an opacity
//! reset at 15 and a SAGP pruning hook at 24, the points cover: between two
//! checkpoints (7), right after one (10), after densification and the reset
//! but before the next checkpoint (16), just before the hook so the resumed
//! run runs the hook itself (23), and after it (33).

use std::path::Path;
use std::process::Command;

use urbangs_tests::{run_ok, stage_bin as bin};

fn train_cmd(scene: &Path, out: &Path) -> Command {
    let mut c = Command::new(bin("urbangs-train"));
    c.arg("--scene").arg(scene).arg("--out").arg(out).args([
        "--iterations",
        "40",
        "--checkpoint-every",
        "5",
        "--max-gaussians",
        "12000",
        "--densify-min-interval",
        "5",
        "--opacity-reset-min-interval",
        "15",
        "--prune-at",
        "0.6",
        "--prune-method",
        "sagp",
        "--sky",
        "on",
    ]);
    c.env_remove("URBANGS_TRAIN_ABORT_AT");
    c
}

#[test]
fn trains_writes_outputs_and_resumes_bit_identically() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = &urbangs_tests::tiny_city().scene;

    let a = tmp.path().join("a");
    run_ok(&mut train_cmd(scene, &a));
    for f in [
        "gaussians.safetensors",
        "point_cloud.ply",
        "model.json",
        "manifest.json",
    ] {
        assert!(a.join(f).is_file(), "missing {f}");
    }
    let stats: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("train_stats.json")).unwrap())
            .unwrap();
    for key in ["final_gaussians", "test_psnr"] {
        assert!(
            stats[key].is_number(),
            "train_stats.json lacks {key}: {stats}"
        );
    }
    // Run-dependent values live in the volatile timings file, outside the
    // artifact's content hash.
    let timings: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("timings.json")).unwrap()).unwrap();
    for key in ["wall_time_s", "iterations_per_s", "peak_rss_bytes"] {
        assert!(
            timings[key].is_number(),
            "timings.json lacks {key}: {timings}"
        );
        assert!(
            stats.get(key).is_none(),
            "{key} is in the hashed train_stats.json"
        );
    }
    let manifest = urbangs_artifacts::manifest::Manifest::read(&a).unwrap();
    let entry = |p: &str| {
        manifest
            .files
            .iter()
            .find(|f| f.path == p)
            .unwrap()
            .volatile
    };
    assert!(entry("timings.json") && !entry("train_stats.json"));
    assert!(!stats["loss_curves"].as_array().unwrap().is_empty());

    let reference = std::fs::read(a.join("gaussians.safetensors")).unwrap();

    for abort in [7, 10, 16, 23, 33] {
        let b = tmp.path().join(format!("b{abort}"));
        let out = train_cmd(scene, &b)
            .env("URBANGS_TRAIN_ABORT_AT", abort.to_string())
            .output()
            .unwrap();
        assert!(!out.status.success(), "the run was to abort at {abort}");
        assert!(!b.exists(), "an aborted run publishes nothing");
        let ckpt = tmp.path().join(format!("b{abort}.work/checkpoint.bin"));
        assert!(ckpt.is_file(), "no checkpoint after aborting at {abort}");
        // What a kill in the middle of a checkpoint write leaves behind.
        let torn = urbangs_artifacts::atomic_file::temporary_for(&ckpt);
        std::fs::write(&torn, b"torn").unwrap();
        let resumed = train_cmd(scene, &b).output().unwrap();
        assert!(resumed.status.success());
        assert!(!torn.exists(), "the torn checkpoint temporary was left");
        let log = String::from_utf8_lossy(&resumed.stderr);
        let from = abort / 5 * 5;
        assert!(
            log.contains(&format!("resuming from iteration {from}")),
            "abort at {abort}: {log}"
        );
        assert!(
            std::fs::read(b.join("gaussians.safetensors")).unwrap() == reference,
            "the run aborted at iteration {abort} and resumed from {from} differs from the uninterrupted one"
        );
    }

    // `--iterations-per-view` replaces `--iterations`: one per training view.
    let c = tmp.path().join("per-view");
    let out = train_cmd(scene, &c)
        .args(["--iterations-per-view", "1"])
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{log}");
    let views: u64 = log
        .lines()
        .find_map(|l| l.split_once(" training views"))
        .and_then(|(head, _)| head.rsplit(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no training-view count in the log: {log}"));
    let stats: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(c.join("train_stats.json")).unwrap())
            .unwrap();
    assert_eq!(stats["iterations"].as_u64(), Some(views), "{stats}");
}
