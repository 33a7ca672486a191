#!/bin/bash
# 0.7 m/s kicks, first eval set only (15 trials, eval seed groups 0/1000/2000), into eval07/.
cd /work/shared_runs/p15s/code
export PYTHONPATH=/work/shared_runs/p15s/code OMP_NUM_THREADS=1
PY=/work/main/.venv/bin/python
S=/work/shared_runs/p15s
V="bnn bnn_si lnn_fd lnn_contact lnn_id"
echo "start $(date -u)"
E="$PY -m pipeline.cli eval-push --kicks 0.7 --trials 15 --seeds 3"
$E --checkpoints $S/ckpt_s0 --controllers expert policy --out $S/eval07/shared > $S/eval07/shared.log 2>&1
for k in 0 1 2; do
  $E --checkpoints $S/ckpt_s$k --controllers $V --out $S/eval07/seed$k > $S/eval07/seed$k.log 2>&1
  echo "push07 seed $k done $(date -u)"
done
$E --checkpoints $S/ckpt_s0 --controllers oracle --out $S/eval07/shared >> $S/eval07/shared.log 2>&1
echo "oracle07 done $(date -u)"
