#!/bin/bash
# v5 stage 4b (issue 34): stage 4's best (iteration 160, exported to runs/v5s4/groundrisk-lite1-v5.onnx by after.sh)
# continued at a third of the peak learning rate (5e-5; stages 3 and 4 both peaked at iteration 160, then lost class
# mIoU at 1.5e-4), 35 minutes, stage 4's flags otherwise (run.sh's, the later flag winning); fp32, 1 thread.
# (What ran spelt every flag out; argparse takes the last of a repeated option, so this is the same command.)
exec "$(dirname "$0")/run.sh" --out runs/v5s4b --init-from runs/v5s4/groundrisk-lite1-v5.onnx --lr 5e-5 \
    --max-minutes 35 "$@"
