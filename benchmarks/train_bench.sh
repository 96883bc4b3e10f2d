#!/usr/bin/env bash
# Trainer benchmarks: coarse training of the synthetic `small`
# city (the default pipeline.yaml up to its coarse stage: 3000 iterations)
# or of the real fixture lund_door (benchmarks/train_lund_door.yaml: the
# OpenSplat peer's split, resolution and 2000 iterations), then the metrics
# stage on the trained model. Prints held-out PSNR/SSIM/LPIPS per view and
# mean, #Gaussians, training wall time, iterations/s and the training
# process's peak RSS.
#
#   benchmarks/train_bench.sh small|lund_door [extra `urbangs run` args]
#   (env WS=workspace (target/bench-train-<which>), BIN=target/release,
#   URBANGS_LPIPS_WEIGHTS (default: the fixture's AlexNet weights))
#
# Writes benchmarks/results/train_<which>.md.
set -euo pipefail
cd "$(dirname "$0")/.."
which=${1:?usage: train_bench.sh small|lund_door [urbangs run args]}
shift
case "$which" in
  small) pipeline=pipeline.yaml ;;
  lund_door) pipeline=benchmarks/train_lund_door.yaml ;;
  *) echo "unknown benchmark '$which' (small or lund_door)" >&2; exit 2 ;;
esac
ws=${WS:-target/bench-train-$which}
bin=${BIN:-target/release}
mkdir -p benchmarks/results "$ws"
"$bin/urbangs" run "$pipeline" --workspace "$ws" --until coarse "$@"
rec=$(ls -t "$ws"/runs/*.json | head -1)
artifact() {
  python3 -c 'import json,sys; r=json.load(open(sys.argv[1])); print(next(j["artifact"] for j in r["jobs"] if j["stage"]==sys.argv[2]))' "$rec" "$1"
}
model=$(artifact coarse)
scene=$(artifact import)
metrics="$ws/metrics-$which"
# An earlier metrics output there is replaced; LPIPS uses the built-in weights.
"$bin/urbangs-metrics" --model "$model" --scene "$scene" --out "$metrics" --save-renders false
python3 benchmarks/train_table.py "$which" "$model" "$metrics" | tee "benchmarks/results/train_$which.md"
