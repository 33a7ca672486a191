#!/bin/bash
cd /work/shared_runs/p15s/code
export PYTHONPATH=/work/shared_runs/p15s/code OMP_NUM_THREADS=1
PY=/work/main/.venv/bin/python
S=/work/shared_runs/p15s
while kill -0 18910 2>/dev/null; do sleep 10; done
echo "start $(date -u)"
$PY -m pipeline.cli bench planner --checkpoints $S/ckpt_s0 --variants bnn bnn_si lnn_fd lnn_contact lnn_id --presets realtime --steps 200 > $S/eval/bench_planner.jsonl 2> $S/eval/bench_planner.err
echo "bench done $(date -u)"
