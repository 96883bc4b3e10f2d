#!/usr/bin/env bash
# Block-count study: 1 block vs 2×2 vs 3×3 on the
# synthetic city with the same refine iterations per view, the default
# pipeline otherwise. SPLIT=per-view (default): every block trains N
# iterations per view it holds (`refine.iterations_per_view`), so each view
# is visited as often as in the one-block run and a block's density control
# gets the schedule of its own run length. SPLIT=total: N iterations in
# total, each of B blocks N/B (short blocks then lose
# their densification steps). The shared prefix (synth → import → priors →
# coarse → sagp) is computed once in one workspace and cached for the other
# configurations; partition → refine → merge → mesh → metrics rerun per
# configuration.
#
#   benchmarks/partition_blocks.sh [PRESET] [N] [COARSE_ITERS] [urbangs run args...]
#   (defaults: tiny 40 600; env SPLIT=per-view|total, WS=workspace
#   (target/bench-blocks-PRESET), BIN=target/debug, JOBS=2, TAG=name of a
#   variant (e.g. nodensify with --set refine.densify=false); further args go
#   to every `urbangs run`, e.g. --set partition.edge_rule=quantile)
#
# Writes benchmarks/results/partition_blocks_<preset>[_<tag>].md (the table) from
# the run records (wall_s, peak_rss_kib per job), each block's
# train_stats.json (iterations) and metrics.json (PSNR, seams, F1) via
# benchmarks/partition_blocks_table.py.
set -euo pipefail
cd "$(dirname "$0")/.."
preset=${1:-tiny}
split=${SPLIT:-per-view}
case "$split" in
  per-view) n=${2:-40} ;;
  total) n=${2:-900} ;;
  *) echo "SPLIT must be per-view or total, got '$split'" >&2; exit 2 ;;
esac
coarse=${3:-600}
extra=("${@:4}")
ws=${WS:-target/bench-blocks-$preset}
bin=${BIN:-target/debug}
jobs=${JOBS:-2}
tag=${TAG:+_$TAG}
mkdir -p benchmarks/results "$ws"
common=(--workspace "$ws" --jobs "$jobs" --gpus "$jobs" --set "synth.preset=$preset" --set "coarse.iterations=$coarse" "${extra[@]}")
# The shared prefix first, so each configuration's elapsed time is its own.
nice -n 10 "$bin/urbangs" run pipeline.yaml "${common[@]}" --until sagp
records=()
for dim in 1 2 3; do
  if [ "$split" = per-view ]; then
    iters=(--set "refine.iterations_per_view=$n")
  else
    iters=(--set "refine.iterations=$(( n / (dim * dim) ))" --set "refine.iterations_per_view=0")
  fi
  echo "== ${dim}x${dim}: ${iters[*]}" >&2
  nice -n 10 "$bin/urbangs" run pipeline.yaml "${common[@]}" \
    "${iters[@]}" --set "partition.block_dim=[$dim,$dim]"
  rec=$(ls -t "$ws"/runs/*.json | head -1)
  cp "$rec" "$ws/blocks${tag}-${dim}x${dim}.json"
  records+=("${dim}x${dim}=$ws/blocks${tag}-${dim}x${dim}.json")
done
# Seam baseline: the one-block model scored over each multi-block plan, so
# the band/away gap of a merged model can be told apart from how hard the
# boundary pixels are anyway (boundaries at quantile edges run through the
# middle of the city).
artifact() { python3 -c 'import json,sys; r=json.load(open(sys.argv[1])); print(next(j["artifact"] for j in r["jobs"] if j["stage"]==sys.argv[2]))' "$1" "$2"; }
one=$ws/blocks${tag}-1x1.json
for dim in 2 3; do
  base=$ws/seam-baseline${tag}-${dim}x${dim}
  rm -rf "$base"
  nice -n 10 "$bin/urbangs-metrics" --model "$(artifact "$one" merge)" --scene "$(artifact "$one" import)" \
    --plan "$(artifact "$ws/blocks${tag}-${dim}x${dim}.json" partition)" --save-renders false --out "$base" >&2
  records+=("baseline-${dim}x${dim}=$base/metrics.json")
done
out=benchmarks/results/partition_blocks_$preset$tag.md
if [ "$split" = per-view ]; then label="$n per view"; else label="$n in total, each of B blocks $n/B"; fi
if [ ${#extra[@]} -gt 0 ]; then label="$label (run args: ${extra[*]})"; fi
python3 benchmarks/partition_blocks_table.py "$preset" "$label" "$coarse" "${records[@]}" >"$out"
cat "$out"
