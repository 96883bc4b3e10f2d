#!/usr/bin/env bash
# Screenshot of a run report with headless Chromium, offline (every host
# name unresolvable), as the browser test opens it:
#   tools/report-screenshot.sh .urbangs/artifacts/report/<key>/report.html docs/images/report.png [WIDTH HEIGHT]
set -euo pipefail
page=$(realpath "$1")
out=$2
width=${3:-1200}
height=${4:-1800}
profile=$(mktemp -d)
trap 'rm -rf "$profile"' EXIT
# Software WebGL opted in (the splat viewer); the viewer draws after the
# load event, so its canvas may still be empty: tests/tests/viewer_load.rs
# with URBANGS_VIEWER_SCREENSHOT waits for it.
"${URBANGS_CHROMIUM:-chromium}" --headless --no-sandbox --use-angle=swiftshader --enable-unsafe-swiftshader \
  --disable-quic --no-first-run \
  --disable-background-networking --disable-component-update --disable-sync \
  --host-resolver-rules='MAP * ~NOTFOUND' --hide-scrollbars \
  --user-data-dir="$profile" --window-size="$width,$height" \
  --screenshot="$(realpath -m "$out")" "file://$page"
