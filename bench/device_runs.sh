#!/bin/bash
# The GPU figures that BENCHMARKS.md lacks, one device call per part (each fits 10 min):
#   bash bench/device_runs.sh sim|retrieval|residual
# Output goes to $OUT (the device machine's return folder) or /tmp/device_out.
# Before it, install the carried wheels (see NOTES.md, Tooling).
set -o pipefail
OUT=${OUT:-/tmp/device_out}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv | tee "$OUT/gpu.txt"
case "$1" in
  sim)        # issues 2 and 3
    timeout 300 python3 -m bench.sim --batches 16384 1024 --steps 20 --c-batch 2048 2>&1 \
      | grep -v Warning | tee "$OUT/sim.txt"
    ( time timeout 180 python3 -m mjx_tactile.demos --episodes 300 --batch 300 --out /tmp/peg ) \
      2>&1 | tail -12 | tee "$OUT/demos.txt"
    cp /tmp/peg/summary.json "$OUT/demos_summary.json" 2>/dev/null ;;
  retrieval)  # issue 4
    timeout 540 python3 -m bench.retrieval --keys 10000 100000 1000000 --encoder-steps 20 2>&1 \
      | grep -v Warning | tee "$OUT/retrieval.txt" ;;
  residual)   # issue 5, reduced to fit one call: prior vs hybrid residual, 2 conditions
    timeout 540 python3 -m train.residual --config=configs/residual.py:gpu \
      --config.workdir=/tmp/residual_gpu --config.demos.dir=/tmp/peg_demonstrator \
      --config.demos.episodes=256 --config.demos.batch=256 \
      --config.variants="('prior','residual_hybrid')" --config.ppo.num_timesteps=1000000 \
      --config.evaluation.seen="({'scene.peg_size': 0.02},)" \
      --config.evaluation.unseen="({'scene.peg_size': 0.025},)" 2>&1 \
      | tr '\r' '\n' | grep -v -E "^I[0-9]{4}|Warning|^$" | tail -60 | tee "$OUT/residual.txt"
    mkdir -p "$OUT/residual_gpu"
    cp /tmp/residual_gpu/*.md /tmp/residual_gpu/*.json /tmp/residual_gpu/*.png "$OUT/residual_gpu/" 2>/dev/null
    cp /tmp/residual_gpu/variants/*/metrics.csv "$OUT/residual_gpu/" 2>/dev/null ;;
  *) echo "usage: $0 sim|retrieval|residual"; exit 2 ;;
esac
