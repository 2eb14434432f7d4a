#!/bin/bash
# v5 stage 2 (issue 34): export, calibrate, quantize, calibrate, evaluate on val; then the discrimination bench at
# the shipped operating point and the NEON false-alarm bench for v5s2 AND v4 int8, all in one session (same code).
# Run from the repository root after training ends:  nohup runs/v5s2/after.sh > runs/v5s2/after.log 2>&1 &
set -euo pipefail
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
R=runs/v5s2; SDD=../shared/data/sdd; G=".venv/bin/groundrisk"; P=".venv/bin/python"; T="--threads 1"
EV="--images $SDD/images --labels $SDD/labels --split $SDD/val.txt --decision-curve $T"
V4=app/weights/groundrisk-lite0-v4-int8.onnx
echo "== export $(date -u +%T)"
$G export $R/best.pt --out $R/groundrisk-lite0-v5.onnx --version 5 \
  --sample $SDD/images/{000,003,005}.jpg --gsd-estimate docs/model/sdd_gsd.json
echo "== calibrate float $(date -u +%T)"
$G calibrate $R/groundrisk-lite0-v5.onnx --data $SDD $T
echo "== quantize $(date -u +%T)"
$G quantize $R/groundrisk-lite0-v5.onnx --out $R/groundrisk-lite0-v5-int8.onnx
echo "== calibrate int8 $(date -u +%T)"
$G calibrate $R/groundrisk-lite0-v5-int8.onnx --data $SDD $T
for m in groundrisk-lite0-v5-int8 groundrisk-lite0-v5; do
  echo "== evaluate $m $(date -u +%T)"
  $G evaluate --model $R/$m.onnx $EV --json $R/eval_$m.json > $R/eval_$m.log 2>&1
done
DISC="--thresholds 0.05 --probables 0.8 --doubts 0.2 $T"
for pair in "v5s2-int8 $R/groundrisk-lite0-v5-int8.onnx" "v4-int8 $V4"; do
  set -- $pair
  echo "== discrimination $1 $(date -u +%T)"
  $P bench/discrimination.py --model $2 $DISC --json $R/disc_$1.json > $R/disc_$1.log 2>&1
  echo "== false alarms (NEON, 3 video frames) $1 $(date -u +%T)"
  $P bench/false_alarms.py --model $2 --frames 0 75 150 $T --json $R/fa_$1.json > $R/fa_$1.log 2>&1
done
echo "== evaluate v4 int8 (same session) $(date -u +%T)"
$G evaluate --model $V4 $EV --json $R/eval_v4-int8.json > $R/eval_v4-int8.log 2>&1
echo "== stage 1 int8 (context) $(date -u +%T)"
$P bench/discrimination.py --model runs/v5/groundrisk-lite0-v5-int8.onnx $DISC --json $R/disc_v5s1-int8.json \
  > $R/disc_v5s1-int8.log 2>&1
$P bench/false_alarms.py --model runs/v5/groundrisk-lite0-v5-int8.onnx --frames 0 75 150 $T \
  --json $R/fa_v5s1-int8.json > $R/fa_v5s1-int8.log 2>&1
echo "== done $(date -u +%T)"
