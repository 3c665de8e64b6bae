#!/usr/bin/env bash
# docs/quality.md's sensor study: `tasks quality` for every sensor model on four tasks (orbit and
# wrist scans), then `tasks fidelity` (acceptance and success in reality) per sensor model.
# Usage: benchmarks/sensor_study.sh OUT [DREMA_CLI]; then python benchmarks/sensor_study.py OUT.
# Resumable: finished reports are kept. About 25 minutes on 2 cores (release build).
set -euo pipefail
OUT=${1:?output folder}
B=${2:-target/release/drema-cli}
mkdir -p "$OUT"
quality() { # sensor, tag, extra args
  for t in slide_block place_cube pick_cup put_in_box; do
    f="$OUT/${2}_${1}_${t}.json"
    [ -s "$f" ] && continue
    # shellcheck disable=SC2086
    "$B" tasks quality --task "$t" --sensor "$1" $3 --json > "$f.tmp" && mv "$f.tmp" "$f"
  done
}
for s in clean depth hand-eye colour segmenter no-masks realistic; do quality "$s" orbit ""; done
for s in clean depth hand-eye no-masks realistic; do quality "$s" wrist "--wrist --views 60"; done
for s in clean depth hand-eye segmenter no-masks realistic; do
  f="$OUT/fidelity_$s.json"
  [ -s "$f" ] && continue
  "$B" tasks fidelity --demos 1 --random 12 --sensor "$s" --json > "$f.tmp" && mv "$f.tmp" "$f"
done
