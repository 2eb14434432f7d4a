#!/bin/bash
# v5 stage 4 (issue 34), what runs after training: export, calibration, int8, then the new model's val, discrimination
# and false-alarm figures (stage 3's and v4's are in runs/v5s3, from the same CPU: all three are deterministic).
set -euo pipefail
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
R=runs/v5s4; SDD=../shared/data/sdd; G=".venv/bin/groundrisk"; P=".venv/bin/python"
EV="--images $SDD/images --labels $SDD/labels --split $SDD/val.txt --decision-curve --threads 1"
M=$R/groundrisk-lite1-v5.onnx; Q=$R/groundrisk-lite1-v5-int8.onnx
echo "== export $(date -u +%T)"
$G export $R/best.pt --out $M --name groundrisk-lite1 --version 5 \
  --sample $SDD/images/{000,003,005}.jpg --gsd-estimate docs/model/sdd_gsd.json
$G calibrate $M --data $SDD --threads 1
$G quantize $M --out $Q
$G calibrate $Q --data $SDD --threads 1
echo "== eval $(date -u +%T)"
$G evaluate --model $Q $EV --json $R/eval_v5s4-int8.json > $R/eval_v5s4-int8.log 2>&1
$G evaluate --model $M $EV --json $R/eval_v5s4-fp32.json > $R/eval_v5s4-fp32.log 2>&1
echo "== disc $(date -u +%T)"
$P bench/discrimination.py --model $Q --thresholds 0.05 --probables '{"4":0.2,"5":0.8}' --doubts 0.2 --threads 1 \
    --json $R/disc_v5s4-int8.json > $R/disc_v5s4-int8.log 2>&1
echo "== fa $(date -u +%T)"
$P bench/false_alarms.py --model $Q --frames 0 75 150 --threads 1 --json $R/fa_v5s4-int8.json > $R/fa_v5s4-int8.log 2>&1
echo "== done $(date -u +%T)"
