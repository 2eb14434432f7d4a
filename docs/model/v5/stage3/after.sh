#!/bin/bash
# v5 stage 3 (issue 34), what ran after training (runs/v5s3/after.sh's export and calibration, then two streams
# side by side on the 2 cores: runs/v5s3/streamA.sh and streamB.sh, merged here). AMD EPYC Zen 5, 1 thread each.
set -euo pipefail
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
R=runs/v5s3; SDD=../shared/data/sdd; G=".venv/bin/groundrisk"; P=".venv/bin/python"
EV="--images $SDD/images --labels $SDD/labels --split $SDD/val.txt --decision-curve --threads 1"
V4=app/weights/groundrisk-lite0-v4-int8.onnx
$G export $R/best.pt --out $R/groundrisk-lite0-v5.onnx --version 5 \
  --sample $SDD/images/{000,003,005}.jpg --gsd-estimate docs/model/sdd_gsd.json
$G calibrate $R/groundrisk-lite0-v5.onnx --data $SDD --threads 1
$G quantize $R/groundrisk-lite0-v5.onnx --out $R/groundrisk-lite0-v5-int8.onnx
$G calibrate $R/groundrisk-lite0-v5-int8.onnx --data $SDD --threads 1
# stage 2's int8, re-made beside its float file (quantize keeps the int8 card next to the float model)
$G quantize bench/models/groundrisk-lite0-v5.onnx --out bench/models/groundrisk-lite0-v5-int8.onnx  # (stage 2's float)
$G calibrate bench/models/groundrisk-lite0-v5-int8.onnx --data $SDD --threads 1
for pair in "v5s3-int8 $R/groundrisk-lite0-v5-int8.onnx" "v5s3-fp32 $R/groundrisk-lite0-v5.onnx" "v4-int8 $V4" \
            "v5s2-int8 bench/models/groundrisk-lite0-v5-int8.onnx"; do
  set -- $pair; $G evaluate --model $2 $EV --json $R/eval_$1.json
done
for pair in "v5s3-int8 $R/groundrisk-lite0-v5-int8.onnx" "v4-int8 $V4"; do
  set -- $pair
  $P bench/discrimination.py --model $2 --thresholds 0.05 --probables '{"4":0.2,"5":0.8}' --doubts 0.2 --threads 1 \
      --json $R/disc_$1.json
  $P bench/false_alarms.py --model $2 --frames 0 75 150 --threads 1 --json $R/fa_$1.json
done
