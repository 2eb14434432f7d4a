#!/bin/bash
# v5 stage 4b (issue 34): stage 4's best (iteration 160, exported to runs/v5s4/groundrisk-lite1-v5.onnx by after.sh)
# continued at a third of the peak learning rate (5e-5; stages 3 and 4 both peaked at iteration 160, then lost class
# mIoU at 1.5e-4), 35 minutes, stage 4's flags otherwise; fp32, 1 thread.
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
exec .venv/bin/groundrisk train --data ../shared/data/sdd --out runs/v5s4b --arch lite1-segformer \
    --init-from runs/v5s4/groundrisk-lite1-v5.onnx \
    --mosaic-prob 0.35 --negative-prob 0.3 --soft-targets runs/soft/v4-int8-d8-t064 --kd-weight 1 \
    --kd-temperature 1 --lr 5e-5 --ema 0.995 --fp32 --threads 1 --warmup-iters 10 \
    --neon-negatives 0.1 --neon-weight 5 --neon-images OSBS_029 SOAP_061 2019_YELL_2_541000_4977000_image_crop \
    --max-minutes 35 "$@"
