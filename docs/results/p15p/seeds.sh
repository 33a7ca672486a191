#!/bin/bash
# training seeds 1, 2 of the pushA-only dreamer (C) and the pushA+planA dreamer (R); value eval; eval-push.
set -e
cd /work/shared_runs/p15p/code
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
PY=/work/main/.venv/bin/python
for s in 1 2; do
  $PY -m pipeline.cli learn /work/shared_runs/p15/pushA --variant dreamer --steps 8000 --checkpoints /work/shared_runs/p15p/ckptC$s --seed $s --no-progress > /work/shared_runs/p15p/learn_dreamerC$s.log 2>&1
  $PY -m pipeline.cli learn /work/shared_runs/p15/pushA --extra-archives /work/shared_runs/p15p/planA --no-clone-extra --variant dreamer --steps 8000 --checkpoints /work/shared_runs/p15p/ckptR$s --seed $s --no-progress > /work/shared_runs/p15p/learn_dreamerR$s.log 2>&1
done
$PY docs/results/p15p/value_eval.py --archive /work/shared_runs/p15/pushA --extra /work/shared_runs/p15p/planA \
  --dreamer pushA:s0=/work/shared_runs/p15/ckpt2/dreamer --dreamer pushA:s1=/work/shared_runs/p15p/ckptC1/dreamer --dreamer pushA:s2=/work/shared_runs/p15p/ckptC2/dreamer \
  --dreamer pushA+planA:s0=/work/shared_runs/p15p/ckptR/dreamer --dreamer pushA+planA:s1=/work/shared_runs/p15p/ckptR1/dreamer --dreamer pushA+planA:s2=/work/shared_runs/p15p/ckptR2/dreamer \
  --out /work/shared_runs/p15p/value_eval_seeds.json > /work/shared_runs/p15p/value_eval_seeds.log 2>&1
for s in 1 2; do
  for k in C R; do
    name=$([ $k = C ] && echo old || echo retrained)_s$s
    $PY -m pipeline.cli eval-push --checkpoints /work/shared_runs/p15p/ckpt$k$s --controllers bnn policy --kicks 0.8 1.0 --trials 21 --seeds 3 \
      --preset realtime --output mean --label :$name --out /work/shared_runs/p15p/eval_$name > /work/shared_runs/p15p/eval_$name.log 2>&1
  done
done
echo seeds done
