# Trainer benchmark on the real fixture lund_door (issue 6): the peer setup,
# OpenSplat v1.1.5 `--cpu` with its defaults, is 323×483 (downscale 4),
# DSC_0001 and DSC_0009 held out (every 8th image by name), 2000 iterations:
# held-out PSNR 30.06 / 35.33 dB (mean 32.70), 38k Gaussians, 19.6 min,
# peak RSS 0.94 GB on a 2-core machine of this kind.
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
