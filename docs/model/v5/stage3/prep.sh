#!/bin/bash
# v5 stage 3 (issue 34) prep: the soft targets (runs/ was wiped by the machine change), then training.
set -euo pipefail
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
echo "== distill $(date -u +%T)"
.venv/bin/python -m app.training.distill app/weights/groundrisk-lite0-v4-int8.onnx --data ../shared/data/sdd \
    --split train.txt --out runs/soft/v4-int8-d8-t064 --threads 1
echo "== train $(date -u +%T)"
exec runs/v5s3/run.sh
