//! A block with too few views is not refined and keeps its coarse
//! Gaussians, end to end through the runner on the tiny city: the plan
//! marks it, the runner fans out only over the refined blocks, and the
//! merged model holds the skipped block's owned coarse Gaussians unchanged
//! (bit for bit) next to the refined blocks' Gaussians.

mod runner_common;

use std::collections::BTreeSet;

use runner_common::{Env, jobs};
use urbangs_artifacts::model::read_model;
use urbangs_artifacts::partition_plan::Plan;
use urbangs_engine::gaussians::Gaussians;

fn pipeline(min_views: usize) -> String {
    format!(
        r#"
dataset: {{from: synth, path: null, kind: mill19}}
stages:
  synth: {{run: synth, params: {{preset: tiny, seed: 0}}}}
  import: {{run: colmap-import, inputs: {{dataset: $dataset}}, params: {{kind: mill19}}}}
  coarse:
    run: train
    inputs: {{scene: import}}
    params: {{mode: coarse, iterations: 60}}
  partition:
    run: partition
    inputs: {{model: coarse, scene: import}}
    params: {{block_dim: [2, 2], min_views: {min_views}, picture_size: 200}}
  refine:
    run: train
    foreach: partition.blocks
    inputs: {{scene: import, model: coarse, plan: partition}}
    params: {{mode: refine, iterations: 10}}
  merge:
    run: merge
    inputs: {{blocks: refine, plan: partition, coarse: coarse}}
"#
    )
}

/// Bit patterns of every mean of `g` whose block (under `plan`) is `block`.
fn means_in(plan: &Plan, g: &Gaussians, block: usize) -> BTreeSet<[u32; 3]> {
    (0..g.len())
        .filter(|&i| {
            let p = glam::DVec3::from_array(g.mean(i).map(f64::from));
            plan.layout.block_of(p) == block
        })
        .map(|i| g.mean(i).map(f32::to_bits))
        .collect()
}

#[test]
fn a_block_without_enough_views_keeps_its_coarse_gaussians() {
    let mut env = Env::new(&pipeline(1));
    env.stage_path = Some(
        urbangs_tests::stage_bin("urbangs-partition")
            .parent()
            .expect("bin dir")
            .to_path_buf(),
    );
    // First the plan alone, to see how many views each block gets.
    env.run(&["--until", "partition"]).assert_ok();
    let plan = Plan::read(&env.artifacts("partition").pop().unwrap()).unwrap();
    let counts: Vec<usize> = plan.blocks.iter().map(|b| b.views.len()).collect();
    let most = *counts.iter().max().unwrap();
    assert!(
        counts.iter().any(|&c| c < most),
        "every 2×2 block of the tiny city has {most} views: {counts:?}"
    );

    // Now only the blocks with the most views qualify.
    env.write_pipeline(&pipeline(most));
    let run = env.run(&["--jobs", "2"]);
    assert_eq!(run.code, 0, "{}\n{}", run.stdout, run.stderr);
    let plan_dir = env
        .artifacts("partition")
        .into_iter()
        .find(|d| Plan::read(d).is_ok_and(|p| p.min_views == most))
        .expect("the second plan");
    let plan = Plan::read(&plan_dir).unwrap();
    let refined = plan.refined_blocks();
    let skipped: Vec<usize> = plan
        .blocks
        .iter()
        .filter(|b| !b.refine && b.num_owned > 0)
        .map(|b| b.index)
        .collect();
    for b in &plan.blocks {
        assert_eq!(b.refine, b.views.len() >= most, "block {}", b.index);
    }
    let owned: Vec<usize> = plan.blocks.iter().map(|b| b.num_owned).collect();
    assert!(
        !refined.is_empty() && !skipped.is_empty(),
        "views per block {counts:?}, owned Gaussians per block {owned:?}"
    );

    let record = run.record.expect("run record");
    let refine_jobs = jobs(&record)
        .into_iter()
        .filter(|(label, _)| label.starts_with("refine"))
        .count();
    assert_eq!(
        refine_jobs,
        refined.len(),
        "one refine job per refined block"
    );

    let (coarse, _) = read_model(&env.artifacts("coarse").pop().unwrap()).unwrap();
    let (merged, _) = read_model(&env.artifacts("merge").pop().unwrap()).unwrap();
    for &j in &skipped {
        let want = means_in(&plan, &coarse, j);
        assert_eq!(want.len(), plan.blocks[j].num_owned);
        assert_eq!(
            means_in(&plan, &merged, j),
            want,
            "block {j} (not refined) must hold exactly its coarse Gaussians"
        );
    }
    let merge_json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(env.artifacts("merge").pop().unwrap().join("merge.json")).unwrap(),
    )
    .unwrap();
    for b in merge_json["merged_from"].as_array().unwrap() {
        let j = b["block"].as_u64().unwrap() as usize;
        assert_eq!(b["refined"].as_bool().unwrap(), refined.contains(&j));
    }
}
