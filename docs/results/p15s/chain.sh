#!/bin/bash
# Issue 15 seeds study: serial chain (one heavy job at a time), code = a git-archive snapshot of issue15s.
cd /work/shared_runs/p15s/code
export PYTHONPATH=/work/shared_runs/p15s/code OMP_NUM_THREADS=1
PY=/work/main/.venv/bin/python
S=/work/shared_runs/p15s
A=/work/shared_runs/p15/pushA
V="bnn bnn_si lnn_fd lnn_contact lnn_id"
STEPS=${STEPS:-3000}
echo "start $(date -u)"
while kill -0 9947 2>/dev/null; do sleep 10; done
echo "train done $(date -u)"
$PY $S/link_roots.py 2> $S/link.log
$PY -m pipeline.cli eval-dynamics $A --checkpoints $S/ckpt_all --variants $V --seeds 0 1 2 --out $S/eval/dynamics --physics-states 4 --no-sample-efficiency --no-exact-structure > $S/eval/dynamics.log 2>&1
echo "dynamics done $(date -u)"
E="$PY -m pipeline.cli eval-push --kicks 0.8 1.0 --trials 15 --seeds 3"
$E --checkpoints $S/ckpt_s0 --controllers expert policy --out $S/eval/shared > $S/eval/shared.log 2>&1
echo "expert policy done $(date -u)"
for k in 0 1 2; do
  $E --checkpoints $S/ckpt_s$k --controllers $V --out $S/eval/seed$k > $S/eval/seed$k.log 2>&1
  echo "push seed $k done $(date -u)"
done
for k in 0 1 2; do
  $PY -m pipeline.cli plan --checkpoints $S/ckpt_s$k --variant policy lnn_fd bnn --preset realtime --episodes 3 --seconds 10 --out $S/eval/plan_s$k > $S/eval/plan_s$k.jsonl 2> $S/eval/plan_s$k.err
  echo "nominal seed $k done $(date -u)"
done
$E --checkpoints $S/ckpt_s0 --controllers oracle --out $S/eval/shared >> $S/eval/shared.log 2>&1
echo "oracle done $(date -u)"
echo "chain done $(date -u)"
