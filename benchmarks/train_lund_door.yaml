# Trainer benchmark on the real fixture lund_door in the setup of the
# OpenSplat v1.1.5 `--cpu` peer (its defaults): 323×483 (downscale 4),
# DSC_0001 and DSC_0009 held out (every 8th image by name), 2000 iterations,
# so the two can be compared (both sets of figures: docs/benchmarks.md).
#
#   benchmarks/train_bench.sh lund_door
#
# No depth/normal priors exist for a real dataset without a prior model, so
# the trainer runs prior-free: L_n and L_id off, L_dn against the rendered
# normal (self-supervised), the flattening loss on.
params:
  engine:
    backend: cpu
dataset:
  path: ../shared/data/lund_door
  kind: colmap
stages:
  import:
    run: colmap-import
    inputs: {dataset: $dataset}
    params: {kind: colmap, resolution: 4, split: llff, llffhold: 8}
  coarse:
    run: train
    inputs: {scene: import}
    params: {mode: coarse, iterations: 2000, sky: "off", backend: "${engine.backend}"}
