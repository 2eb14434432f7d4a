#!/bin/bash
# v5 stage 4 (issue 34, the larger encoders): Lite1 deepened from stage 3's Lite0 (bench/models/groundrisk-lite0-v5.onnx,
# app/training/deepen.py: every Lite0 weight in place, one added residual block per middle stage starting as the
# identity, from Lite1's ImageNet weights), stage 3's flags otherwise; fp32, 1 thread.
# Resume after a kill: run this again with --resume appended.
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
exec .venv/bin/groundrisk train --data ../shared/data/sdd --out runs/v5s4 --arch lite1-segformer \
    --init-from bench/models/groundrisk-lite0-v5.onnx \
    --mosaic-prob 0.35 --negative-prob 0.3 --soft-targets runs/soft/v4-int8-d8-t064 --kd-weight 1 \
    --kd-temperature 1 --lr 1.5e-4 --ema 0.995 --fp32 --threads 1 --warmup-iters 10 \
    --neon-negatives 0.1 --neon-weight 5 --neon-images OSBS_029 SOAP_061 2019_YELL_2_541000_4977000_image_crop \
    --max-minutes 80 "$@"
