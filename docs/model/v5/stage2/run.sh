#!/bin/bash
# v5 stage 2 (issue 34): from stage 1's float weights, stage-1 flags + NEON negatives; fp32, 1 thread.
# NEON: SOAP_031 and 2019_YELL_2_528000_4978000_image_crop2 are held out for the false-alarm bench.
# Iterations 1-31 ran with --neon-weight 1 (NEON loss ~0.007, too small to matter); resumed at 31 with 5.
# Resume after a kill: run this again with --resume appended (same flags).
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
exec .venv/bin/groundrisk train --data ../shared/data/sdd --out runs/v5s2 \
    --init-from bench/models/groundrisk-lite0-v5.onnx \
    --mosaic-prob 0.35 --negative-prob 0.3 --soft-targets runs/soft/v4-int8-d8-t064 --kd-weight 2 \
    --kd-temperature 1 --lr 1e-4 --ema 0.995 --fp32 --threads 1 --warmup-iters 10 \
    --neon-negatives 0.1 --neon-weight 5 --neon-images OSBS_029 SOAP_061 2019_YELL_2_541000_4977000_image_crop \
    --max-minutes 97 "$@"
