//! Partition → refine (fan-out) → merge on the tiny synthetic city, through
//! the runner: the plan covers every Gaussian once, each block is its own
//! cached job, the merged model holds exactly the Gaussians each block
//! owns, and it is seamless: on the test views that straddle a block
//! boundary, PSNR in a band along the projected boundary is not markedly
//! worse than away from it (the metrics stage's seamlessness check, run on
//! the merged model and, as the content baseline, on the coarse model).

mod runner_common;

use runner_common::{Env, jobs};
use urbangs_artifacts::metrics::Metrics;
use urbangs_artifacts::model::read_model;
use urbangs_artifacts::partition_plan::Plan;

const PIPELINE: &str = r#"
dataset: {from: synth, path: null, kind: mill19}
stages:
  synth: {run: synth, params: {preset: tiny, seed: 0}}
  import: {run: colmap-import, inputs: {dataset: $dataset}, params: {kind: mill19}}
  coarse:
    run: train
    inputs: {scene: import}
    params: {mode: coarse, iterations: 120}
  partition:
    run: partition
    inputs: {model: coarse, scene: import}
    params: {block_dim: [2, 2], min_views: 1, picture_size: 200}
  refine:
    run: train
    foreach: partition.blocks
    inputs: {scene: import, model: coarse, plan: partition}
    params: {mode: refine, iterations: 40}
  merge:
    run: merge
    inputs: {blocks: refine, plan: partition, coarse: coarse}
  metrics:
    run: metrics
    inputs: {model: merge, scene: import, plan: partition, reference: coarse}
    params: {save_renders: false}
"#;

/// How much lower the boundary band's PSNR may be than the rest of the
/// surface before the merged model counts as having seams.
const MAX_BAND_DEFICIT_DB: f64 = 1.0;

#[test]
fn blocks_refine_independently_and_merge_by_ownership() {
    let mut env = Env::new(PIPELINE);
    env.stage_path = Some(
        urbangs_tests::stage_bin("urbangs-partition")
            .parent()
            .expect("bin dir")
            .to_path_buf(),
    );
    let run = env.run(&["--jobs", "2"]);
    assert_eq!(
        run.code, 0,
        "pipeline failed:\n{}\n{}",
        run.stdout, run.stderr
    );

    let plan_dir = env
        .artifacts("partition")
        .pop()
        .expect("partition artifact");
    let plan = Plan::read(&plan_dir).unwrap();
    let (coarse, _) = read_model(&env.artifacts("coarse").pop().unwrap()).unwrap();
    let owned: usize = plan.blocks.iter().map(|b| b.num_owned).sum();
    assert_eq!(owned, coarse.len(), "every coarse Gaussian has one owner");
    assert!(plan_dir.join("partition.png").is_file());
    for b in &plan.blocks {
        let m = plan.members(&plan_dir, b.index).unwrap();
        assert_eq!(m.owned.len(), b.num_owned);
        for &i in &m.owned {
            let p = glam::DVec3::from_array(coarse.mean(i as usize).map(f64::from));
            assert_eq!(plan.layout.block_of(p), b.index);
        }
    }

    let refined = plan.blocks.iter().filter(|b| b.refine).count();
    assert!(
        refined >= 2,
        "the tiny city should give several trainable blocks: {refined}"
    );
    let record = run.record.expect("run record");
    let refine_jobs = jobs(&record)
        .into_iter()
        .filter(|(label, _)| label.starts_with("refine"))
        .count();
    assert_eq!(refine_jobs, refined);

    let (merged, _) = read_model(&env.artifacts("merge").pop().unwrap()).unwrap();
    for i in 0..merged.len() {
        assert!(merged.mean(i).iter().all(|v| v.is_finite()));
    }
    let merge_json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(env.artifacts("merge").pop().unwrap().join("merge.json")).unwrap(),
    )
    .unwrap();
    let kept: u64 = merge_json["merged_from"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b["kept"].as_u64().unwrap())
        .sum();
    assert_eq!(kept as usize, merged.len());

    let merged_seams = Metrics::read(&env.artifacts("metrics").pop().unwrap())
        .unwrap()
        .seams
        .expect("no seamlessness check");
    eprintln!("seams: {merged_seams:?}");
    assert_eq!(merged_seams.depth, "gt", "the synthetic city has GT depth");
    assert!(
        !merged_seams.views.is_empty(),
        "no test view straddles a block boundary: {merged_seams:?}"
    );
    let (band, away) = (
        merged_seams.psnr_band.unwrap(),
        merged_seams.psnr_away.unwrap(),
    );
    assert!(
        band >= away - MAX_BAND_DEFICIT_DB,
        "merged model has a seam: PSNR {band:.2} dB along block boundaries vs {away:.2} dB away"
    );
    // Relative to what the content alone does to the band (the reference,
    // the coarse model, was never split), merging adds no deficit either.
    let excess = merged_seams
        .excess_deficit()
        .expect("the reference model was scored on the same pixels");
    assert!(
        merged_seams.views.iter().all(|v| v.reference.is_some()),
        "every straddling view has its reference score"
    );
    assert!(
        excess <= MAX_BAND_DEFICIT_DB,
        "merging widened the band deficit by {excess:.2} dB over the coarse model's"
    );

    let again = env.run(&[]);
    assert_eq!(again.code, 0);
    assert!(
        again.executed().is_empty(),
        "second run re-executed {:?}",
        again.executed()
    );
}
