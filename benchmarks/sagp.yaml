# The pruning comparison: global pruning of the coarse model at the same
# pruned fraction with SAGP, LightGaussian and plain opacity, against no
# pruning (paper §3.3; the paper's figures and ours are in
# docs/benchmarks.md).
#
#   urbangs batch benchmarks/sagp.yaml
#   urbangs batch benchmarks/sagp.yaml --set synth.preset=small --set coarse.iterations=3000 \
#       --set refine.iterations=1500
#
# The `sagp` stage sits between coarse training and partitioning; its params
# `method` (sagp | lightgaussian | lwp | opacity) and `fraction` (share of the
# Gaussians pruned, rule=fraction) are all that differ, so every entry shares
# the dataset, import, priors and the coarse model, and only pruning,
# partition, refinement, merge, mesh and metrics run per entry. "No pruning"
# is fraction 0 (the stage still runs, keeping every Gaussian). The batch
# report's stage-cost table gives the peak RSS of the refine stage that
# follows each method (the largest block).
#
# The common settings match benchmarks/ablation.yaml, so the `sagp` entry is
# the ablation's `full` entry and costs nothing when both batches share a
# workspace.
name: sagp
pipeline: ../pipeline.yaml
set:
  synth.preset: tiny
  coarse.iterations: 300
  refine.iterations: 100
entries:
  - name: no-pruning
    set: {sagp.fraction: 0.0}
  - name: sagp
    set: {sagp.method: sagp, sagp.fraction: 0.6}
  - name: lightgaussian
    set: {sagp.method: lightgaussian, sagp.fraction: 0.6}
  - name: opacity
    set: {sagp.method: opacity, sagp.fraction: 0.6}
