# The paper's ablation of the Depth-Consistent D-Normal regulariser
# (urbangs.tex, Table "tab:ablation": w/o D-Normal, w/o Depth Consistency,
# w/o Geometry-Aware Confidence, Full) on the synthetic city, one command:
#
#   urbangs batch benchmarks/ablation.yaml
#   urbangs batch benchmarks/ablation.yaml --set synth.preset=small \
#       --set coarse.iterations=3000 --set refine.iterations=1500   # the default city and schedule
#
# Each switch is applied to coarse training AND block refinement (both are
# `urbangs-train`). The train params are `w_dnormal` (λ2, L_dn),
# `w_inv_depth` (λ3, the confidence-weighted inverse-depth loss = "depth
# consistency") and `confidence` (w_d on/off; off, the default, means
# w_d = 1, so `full` is the paper's "w/o confidence" row and
# `with-confidence` its Full);
# `rgb-only` also drops the normal-prior term `w_normal` (λ1). The
# dataset, import and priors are shared by every entry through the cache;
# each entry trains its own coarse model.
#
# The common settings below are CI-sized (the tiny city, short schedules) so
# the whole batch runs in minutes on a CPU. LPIPS uses the weights built
# into the metrics stage (metrics.lpips_weights overrides them).
name: ablation
pipeline: ../pipeline.yaml
set:
  synth.preset: tiny
  coarse.iterations: 300
  refine.iterations: 100
entries:
  - name: no-dnormal
    note: "Table tab:ablation row 'w/o D-Normal'"
    set: {coarse.w_dnormal: 0, refine.w_dnormal: 0}
  - name: no-depth-consistency
    note: "row 'w/o Depth Consistency' (inverse-depth loss off)"
    set: {coarse.w_inv_depth: 0, refine.w_inv_depth: 0}
  - name: with-confidence
    note: "the paper's Full: w_d on (our default is w_d = 1, which is the paper's row 'w/o Geometry-Aware Confidence')"
    set: {coarse.confidence: true, refine.confidence: true}
  - name: rgb-only
    note: "no geometry regulariser (lambda1 = lambda2 = lambda3 = 0); the scale loss L_s stays, it flattens the Gaussians"
    set: {coarse.w_normal: 0, coarse.w_dnormal: 0, coarse.w_inv_depth: 0, refine.w_normal: 0, refine.w_dnormal: 0, refine.w_inv_depth: 0}
  - name: full
    note: "row 'Full'"
