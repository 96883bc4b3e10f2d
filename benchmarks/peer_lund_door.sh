#!/usr/bin/env bash
# Side by side with the CPU benchmark peer, OpenSplat 1.1.5 `--cpu` (built by
# ../shared/peer/build.sh; never in CI), on lund_door in the peer's setup:
# 323×483 (downscale 4), DSC_0001 and DSC_0009 held out, both engines at the
# same resolution (the peer with --num-downscales 0). One after the other on
# this machine, so the ratios compare like with like:
#
#   1. speed at a fixed count: SPEED_ITERS iterations (300) from the sparse
#      points (11,384 Gaussians), densification off in both;
#   2. the full runs: ITERS iterations (2000), each engine's defaults, and
#      ours again for every budget in BUDGETS (densify_budget) and every
#      count in SHORT (ITERS replaced by that many iterations);
#
# then writes benchmarks/results/peer_lund_door.md: s/iter, wall, held-out
# PSNR per run and the ratios the CPU-engine issue asks for.
#
#   benchmarks/peer_lund_door.sh PEER        # PEER: the peer's opensplat-cpu wrapper
#   (env PARTS="speed full" (either or both), ITERS=2000, SPEED_ITERS=300,
#    BUDGETS="45000 25000", SHORT="1000",
#    BIN=target/release, WORK=target/peer-bench: each invocation writes its
#    logs, models and workspaces under WORK/run-<time>-<pid>/)
set -euo pipefail
cd "$(dirname "$0")/.."
peer=${1:?usage: peer_lund_door.sh PEER (the opensplat-cpu built by ../shared/peer/build.sh)}
[ -x "$peer" ] || { echo "peer '$peer' is not an executable" >&2; exit 2; }
iters=${ITERS:-2000}
speed_iters=${SPEED_ITERS:-300}
budgets=${BUDGETS-45000 25000}
short=${SHORT-1000}
parts=${PARTS:-speed full}
bin=${BIN:-target/release}
work=${WORK:-target/peer-bench}
data=../shared/data/lund_door
holdout=DSC_0001.JPG,DSC_0009.JPG
# Every invocation trains in fresh workspaces of its own (a cached stage
# would report its first run's time); the converted scene is shared.
run_dir="$work/run-$(date -u +%Y%m%dT%H%M%SZ)-$$"
mkdir -p "$run_dir" benchmarks/results
rows="$run_dir/rows.tsv"
: >"$rows"

# The peer reads binary COLMAP models only: a scene folder with the fixture's
# images (linked, never modified) and a converted model.
scene="$work/lund_door-bin"
if [ ! -f "$scene/sparse/0/images.bin" ]; then
  mkdir -p "$scene/sparse/0"
  ln -sfn "$(cd "$data/images" && pwd)" "$scene/images"
  python3 ../shared/peer/colmap_txt2bin.py "$data/sparse/0" "$scene/sparse/0"
fi

# peer NAME ITERATIONS [ARGS...]: one peer run; appends its row.
peer_run() {
  local name=$1 n=$2
  shift 2
  local log="$run_dir/peer-$name.log"
  local t0 t1
  t0=$(date +%s.%N)
  "$peer" "$scene" -d 4 -n "$n" --num-downscales 0 --cpu --holdout "$holdout" \
    -o "$run_dir/peer-$name.ply" "$@" >"$log" 2>&1
  t1=$(date +%s.%N)
  python3 - "$name" "$n" "$log" "$t0" "$t1" >>"$rows" <<'PY'
import re, sys
name, n, log, t0, t1 = sys.argv[1:6]
text = open(log).read()
total = re.search(r"\[timing\] total train ([0-9.]+) s for ([0-9]+) steps", text)
psnr = re.search(r"\[holdout\] mean PSNR ([0-9.]+) dB", text)
count = re.search(r"final gaussians ([0-9]+)", text)
if not total or not psnr:
    sys.exit(f"peer run {name}: no timing or hold-out line in {log}")
s_iter = float(total.group(1)) / int(total.group(2))
print("\t".join([f"OpenSplat {name}", n, f"{int(count.group(1)):,}" if count else "—",
                 f"{s_iter:.4f}", f"{float(t1) - float(t0):.1f}", f"{float(psnr.group(1)):.2f}"]))
PY
}

# ours NAME ITERATIONS [--set ...]: one run of the trainer stage and the
# metrics stage on its model; appends its row.
ours_run() {
  local name=$1 n=$2
  shift 2
  local ws="$run_dir/ours-$name"
  local t0 t1
  t0=$(date +%s.%N)
  "$bin/urbangs" run benchmarks/train_lund_door.yaml --workspace "$ws" --until coarse \
    --set coarse.iterations="$n" "$@" >"$ws.log" 2>&1
  t1=$(date +%s.%N)
  local rec model scene_art
  rec=$(ls -t "$ws"/runs/*.json | head -1)
  artifact() {
    python3 -c 'import json,sys; r=json.load(open(sys.argv[1])); print(next(j["artifact"] for j in r["jobs"] if j["stage"]==sys.argv[2]))' "$rec" "$1"
  }
  model=$(artifact coarse)
  scene_art=$(artifact import)
  "$bin/urbangs-metrics" --model "$model" --scene "$scene_art" --out "$ws/metrics" \
    --save-renders false >"$ws.metrics.log" 2>&1
  python3 - "$name" "$model" "$ws/metrics" "$t0" "$t1" >>"$rows" <<'PY'
import json, sys
from pathlib import Path
name, model, metrics, t0, t1 = sys.argv[1:6]
stats = json.loads((Path(model) / "train_stats.json").read_text())
timings = json.loads((Path(model) / "timings.json").read_text())
m = json.loads((Path(metrics) / "metrics.json").read_text())
s_iter = 1.0 / timings["iterations_per_s"]
print("\t".join([f"UrbanGS-rs {name}", str(stats["iterations"]), f"{stats['final_gaussians']:,}",
                 f"{s_iter:.4f}", f"{float(t1) - float(t0):.1f}", f"{m['psnr']:.2f}"]))
PY
}

if [[ " $parts " == *" speed "* ]]; then
  ours_run "fixed-count" "$speed_iters" --set coarse.densify=false
  peer_run "fixed-count" "$speed_iters" --warmup-length 1000000000
fi
if [[ " $parts " == *" full "* ]]; then
  ours_run "default" "$iters"
  peer_run "default" "$iters"
  for b in $budgets; do
    ours_run "budget-$b" "$iters" --set coarse.densify_budget="$b"
  done
  for n in $short; do
    for b in "" $budgets; do
      if [ -z "$b" ]; then
        ours_run "$n-it" "$n"
      else
        ours_run "$n-it-budget-$b" "$n" --set coarse.densify_budget="$b"
      fi
    done
  done
fi

python3 - "$rows" "$iters" >benchmarks/results/peer_lund_door.md <<'PY'
import sys
rows = [l.rstrip("\n").split("\t") for l in open(sys.argv[1]) if l.strip()]
iters = sys.argv[2]
by = {r[0]: r for r in rows}
print("### lund_door side by side with OpenSplat 1.1.5 `--cpu` (benchmarks/peer_lund_door.sh)\n")
print("| run | iterations | #Gaussians (end) | s/iter | wall (s) | held-out PSNR (dB) |")
print("| --- | ---: | ---: | ---: | ---: | ---: |")
for r in rows:
    print("| " + " | ".join(r) + " |")
print()
ours_fixed, peer_fixed = by.get("UrbanGS-rs fixed-count"), by.get("OpenSplat fixed-count")
if ours_fixed and peer_fixed:
    print(f"- Per iteration at the sparse points' count, densification off: the peer takes "
          f"{float(peer_fixed[3]) / float(ours_fixed[3]):.2f}× our time.")
peer = by.get("OpenSplat default")
if peer:
    target, budget = float(peer[5]), float(peer[4]) / 25
    hits = [r for r in rows if r[0].startswith("UrbanGS-rs") and r[0] != "UrbanGS-rs fixed-count"
            and float(r[5]) >= target]
    best = min(hits, key=lambda r: float(r[4]), default=None)
    print(f"- The peer's {iters}-iteration held-out PSNR, {target:.2f} dB, in {float(peer[4]):.0f} s; "
          f"a 25th of that is {budget:.0f} s.")
    if best:
        print(f"- Our fastest run that reaches it: {best[0]}, {float(best[4]):.0f} s "
              f"({float(peer[4]) / float(best[4]):.1f}× sooner).")
    else:
        print("- None of our runs reaches it.")
PY
cat benchmarks/results/peer_lund_door.md
