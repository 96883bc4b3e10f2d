#!/usr/bin/env bash
# Block-count study (issue 9 acceptance): 1 block vs 2×2 vs 3×3 on the
# synthetic city with the same total refine iterations (so each view gets
# about the same number of iterations: a B-block run gives each block
# TOTAL/B), the default pipeline otherwise. The shared prefix (synth →
# import → priors → coarse → sagp) is computed once in one workspace and
# cached for the other configurations; partition → refine → merge → mesh →
# metrics rerun per configuration.
#
#   benchmarks/partition_blocks.sh [PRESET] [TOTAL_REFINE_ITERS] [COARSE_ITERS] [urbangs run args...]
#   (defaults: tiny 900 600; env WS=workspace (target/bench-blocks-PRESET),
#   BIN=target/debug, JOBS=2; further args go to every `urbangs run`, e.g.
#   --set partition.edge_rule=quantile)
#
# Writes benchmarks/results/partition_blocks_<preset>.md (the table) from
# the run records (wall_s, peak_rss_kib per job) and metrics.json (PSNR,
# seams, F1) via benchmarks/partition_blocks_table.py.
set -euo pipefail
cd "$(dirname "$0")/.."
preset=${1:-tiny}
total=${2:-900}
coarse=${3:-600}
extra=("${@:4}")
ws=${WS:-target/bench-blocks-$preset}
bin=${BIN:-target/debug}
jobs=${JOBS:-2}
mkdir -p benchmarks/results "$ws"
common=(--workspace "$ws" --jobs "$jobs" --gpus "$jobs" --set "synth.preset=$preset" --set "coarse.iterations=$coarse" "${extra[@]}")
# The shared prefix first, so each configuration's elapsed time is its own.
nice -n 10 "$bin/urbangs" run pipeline.yaml "${common[@]}" --until sagp
records=()
for dim in 1 2 3; do
  it=$(( total / (dim * dim) ))
  echo "== ${dim}x${dim}: refine.iterations=$it" >&2
  nice -n 10 "$bin/urbangs" run pipeline.yaml "${common[@]}" \
    --set "refine.iterations=$it" --set "partition.block_dim=[$dim,$dim]"
  rec=$(ls -t "$ws"/runs/*.json | head -1)
  cp "$rec" "$ws/blocks-${dim}x${dim}.json"
  records+=("${dim}x${dim}=$ws/blocks-${dim}x${dim}.json")
done
out=benchmarks/results/partition_blocks_$preset.md
python3 benchmarks/partition_blocks_table.py "$preset" "$total" "$coarse" "${records[@]}" >"$out"
cat "$out"
