# The default UrbanGS pipeline: the synthetic city, end to end.
#
#   urbangs run                                  # everything
#   urbangs run --until coarse                   # stop after coarse training
#   urbangs run --set synth.preset=tiny          # the tiny city (seconds)
#   urbangs run --set dataset.path=/data/lund_door --set dataset.kind=colmap
#                                                # a real COLMAP dataset; synth is skipped
#   urbangs run --set dataset.path=/data/photos --set dataset.kind=images
#                                                # a folder of photos: sfm runs COLMAP first
#   urbangs dag --format mermaid                 # draw this file
#
# Each stage runs the executable `urbangs-<run>` with its params merged over
# the defaults it reports (`urbangs-<run> --describe`); every stage's output
# is a cached, versioned artifact under <workspace>/artifacts/<stage>/<key>/.

# Global sections. A stage param written as "${engine.backend}" takes the
# value from here (with its type), so `--set engine.backend=wgpu` changes it
# for every stage that references it and only those stages rerun.
params:
  engine:
    backend: cpu

# Where `$dataset` inputs come from: the artifact of stage `from` (the
# synthetic city) while `path` is null; otherwise the directory `path`,
# hashed by content for the cache keys, and stage `from` is not run.
# `kind` is the dataset layout (colmap, mill19, urbanscene3d, gauu); the
# synthetic city uses the mill19 layout. `kind: images` is a folder of
# photos: stage sfm reconstructs it with COLMAP and every other `$dataset`
# input reads sfm's COLMAP dataset, as kind colmap (`convert`); for any
# other kind sfm is skipped and inputs naming it are left unwired.
dataset:
  from: synth
  path: null
  kind: mill19
  convert:
    images: {stage: sfm, kind: colmap}

stages:
  synth:
    run: synth
    params: {preset: small, seed: 0}

  # Structure from motion on a folder of photos (docs/sfm.md).
  sfm:
    run: sfm
    inputs: {images: $dataset}

  import:
    run: colmap-import
    inputs: {dataset: $dataset}
    params: {kind: "${dataset.kind}"}

  priors:
    run: align-priors
    inputs: {scene: import, dataset: $dataset}

  coarse:
    run: train
    inputs: {scene: import, priors: priors}
    # 30k iterations is the paper's schedule; a tenth of it keeps the
    # synthetic city's coarse stage to minutes on a CPU (the schedules scale
    # with the count; timings in docs/benchmarks.md).
    params: {mode: coarse, iterations: 3000, backend: "${engine.backend}"}

  sagp:
    run: sagp
    inputs: {model: coarse, scene: import}

  partition:
    run: partition
    inputs: {model: sagp, scene: import}

  # One job per block of the partition plan (known only once partition has
  # run); each block is its own cached artifact, so a failed block reruns
  # alone. One GPU slot each: `--gpus N` refines N blocks at once.
  refine:
    run: train
    foreach: partition.blocks
    inputs: {scene: import, priors: priors, model: sagp, plan: partition}
    params: {mode: refine, iterations: 1500, backend: "${engine.backend}"}
    resources: {gpus: 1}

  # `blocks` receives every refined block, in block order; `coarse` fills
  # the blocks that had too few views to be refined.
  merge:
    run: merge
    inputs: {blocks: refine, plan: partition, coarse: sagp}

  mesh:
    run: mesh
    inputs: {model: merge, scene: import}

  metrics:
    run: metrics
    # plan: the seamlessness check (PSNR along block boundaries vs away);
    # reference: the same pixels on the model the blocks started from.
    inputs: {model: merge, mesh: mesh, scene: import, plan: partition, reference: sagp}

  # The page of the run: the run record comes from the runner; `urbangs
  # report --workspace DIR` regenerates it.
  report:
    run: report
    inputs: {metrics: metrics, plan: partition, mesh: mesh, scene: import, model: merge, coarse: coarse, sagp: sagp, blocks: refine, sfm: sfm}
