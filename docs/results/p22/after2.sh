#!/bin/bash
# after the ranking: bench planner (machine NOT idle), then one more learned arm
cd /work/wt22
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
L=.venv/bin/loco
while kill -0 15132 2>/dev/null; do sleep 5; done
t=$(date +%s)
$L bench planner --checkpoints /work/runs/p22/ckpt --variants bnn --presets learned_value realtime --steps 200 \
  > /work/runs/p22/bench_planner.jsonl
echo "bench $(( $(date +%s)-t )) s"
bash /work/runs/p22/variant.sh
