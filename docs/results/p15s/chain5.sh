#!/bin/bash
# Second eval set: 15 more trials per magnitude (eval seed groups 3000, 4000, 5000), same checkpoints.
cd /work/shared_runs/p15s/code
export PYTHONPATH=/work/shared_runs/p15s/code OMP_NUM_THREADS=1
PY=/work/main/.venv/bin/python
S=/work/shared_runs/p15s
V="bnn bnn_si lnn_fd lnn_contact lnn_id"
while kill -0 17286 2>/dev/null; do sleep 10; done
echo "start $(date -u)"
E="$PY -m pipeline.cli eval-push --kicks 0.8 1.0 --trials 15 --seeds 3 --seed 3000"
$E --checkpoints $S/ckpt_s0 --controllers expert policy --out $S/eval2/shared > $S/eval2/shared.log 2>&1
for k in 0 1 2; do
  $E --checkpoints $S/ckpt_s$k --controllers $V --out $S/eval2/seed$k > $S/eval2/seed$k.log 2>&1
  echo "push2 seed $k done $(date -u)"
done
$E --checkpoints $S/ckpt_s0 --controllers oracle --out $S/eval2/shared >> $S/eval2/shared.log 2>&1
echo "oracle2 done $(date -u)"
