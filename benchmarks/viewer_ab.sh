#!/usr/bin/env bash
# Load time of the splat viewer against an earlier revision of it, side by
# side: the same page twice (this build's viewer.js and REV's), opened in
# alternation, ROUNDS rounds of two loads each (tests/tests/viewer_load.rs).
#
#   benchmarks/viewer_ab.sh MODEL SCENE REV [ROUNDS]
#
# MODEL and SCENE as `urbangs view` takes them; REV a git revision whose
# stages/src/report/splat_viewer/viewer.js is the baseline. Prints each
# load's `loadMs` (and `sharpMs` where the viewer reports it).
set -euo pipefail
model=$1 scene=$2 rev=$3 rounds=${4:-3}
root=$(git rev-parse --show-toplevel)
cd "$root"
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
cargo build -q --workspace --bins
./target/debug/urbangs view "$model" --scene "$scene" --out "$dir/now" > /dev/null
cp -r "$dir/now" "$dir/base"
git show "$rev:stages/src/report/splat_viewer/viewer.js" > "$dir/base/assets/splats/viewer.js"
for _ in $(seq "$rounds"); do
  for v in base now; do
    URBANGS_VIEWER_PAGE="$dir/$v/index.html" URBANGS_VIEWER_ROUNDS=2 \
      cargo test -q -p urbangs-tests --test viewer_load -- --ignored --nocapture 2>&1 |
      grep -o '"loadMs":[0-9.]*\|"sharpMs":[0-9.]*' | sed "s/^/$v /" | tr '\n' ' '
    echo
  done
done
