#!/bin/bash
# v5 stage 3 (issue 34): from stage 2's float weights (bench/models/groundrisk-lite0-v5.onnx), stage-2 flags with
# KD weight 1 (was 2: class mIoU lost to v4 on door/window) and a higher peak lr 1.5e-4; fp32, 1 thread.
# Same held-out NEON images as stage 2 (SOAP_031, 2019_YELL_2_528000_4978000_image_crop2).
# Resume after a kill: run this again with --resume appended.
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
exec .venv/bin/groundrisk train --data ../shared/data/sdd --out runs/v5s3 \
    --init-from bench/models/groundrisk-lite0-v5.onnx \
    --mosaic-prob 0.35 --negative-prob 0.3 --soft-targets runs/soft/v4-int8-d8-t064 --kd-weight 1 \
    --kd-temperature 1 --lr 1.5e-4 --ema 0.995 --fp32 --threads 1 --warmup-iters 10 \
    --neon-negatives 0.1 --neon-weight 5 --neon-images OSBS_029 SOAP_061 2019_YELL_2_541000_4977000_image_crop \
    --max-minutes 100 "$@"
