#!/bin/bash
# The measurements a model version needs before it ships, on its exported float file and int8 copy:
# temperature calibration, validated-domain threshold, val metrics with the decision curve (each written
# into the file's card), and the altitude benchmark of the int8 file.
#   bench/ship_model.sh runs/v3/groundrisk-lite0-v3.onnx runs/v3/groundrisk-lite0-v3-int8.onnx v3
# Writes docs/model/<tag>/ (plots, val_metrics*.json) and docs/bench/{domain,altitude}_<tag>*.json|png.
set -euo pipefail
FLOAT=$1 INT8=$2 TAG=$3
SDD=${SDD:-../shared/data/sdd}
PY=${PY:-.venv/bin/python}
EV="--images $SDD/images --labels $SDD/labels --split $SDD/val.txt --decision-curve"
mkdir -p "docs/model/$TAG" docs/bench
for M in "$FLOAT" "$INT8"; do
  S=$([[ $M == "$INT8" ]] && echo _int8 || echo "")
  echo "== $M $(date -u +%T)"
  $PY -m app.cli calibrate "$M" --data "$SDD" --plot "docs/model/$TAG/reliability$S.png"
  $PY bench/domain.py --model "$M" --data "$SDD" --json "docs/bench/domain_$TAG$S.json" --write-card
  PLOTS=$([[ $M == "$INT8" ]] && echo "--plots docs/model/$TAG" || echo "")
  # shellcheck disable=SC2086
  $PY -m app.cli evaluate --model "$M" $EV --json "docs/model/$TAG/val_metrics$S.json" $PLOTS --write-card
done
echo "== altitude $(date -u +%T)"
$PY bench/altitude.py --model "$INT8" --data "$SDD" --json "docs/bench/altitude_${TAG}_int8.json" \
    --plot "docs/bench/altitude_${TAG}_int8.png"
echo "== done $(date -u +%T)"
