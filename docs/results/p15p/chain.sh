#!/bin/bash
# control dreamer (pushA only, this code, same seed/steps), value eval of all three, then eval-push of all three.
set -e
cd /work/shared_runs/p15p/code
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
PY=/work/main/.venv/bin/python
$PY -m pipeline.cli learn /work/shared_runs/p15/pushA --variant dreamer --steps 8000 --checkpoints /work/shared_runs/p15p/ckptC --seed 0 --no-progress > /work/shared_runs/p15p/learn_dreamerC.log 2>&1
$PY docs/results/p15p/value_eval.py --archive /work/shared_runs/p15/pushA --extra /work/shared_runs/p15p/planA \
  --dreamer old=/work/shared_runs/p15/ckpt2/dreamer --dreamer control=/work/shared_runs/p15p/ckptC/dreamer \
  --dreamer retrained=/work/shared_runs/p15p/ckptR/dreamer --out /work/shared_runs/p15p/value_eval.json > /work/shared_runs/p15p/value_eval.log 2>&1
for tag in old:/work/shared_runs/p15/ckpt2 retrained:/work/shared_runs/p15p/ckptR control:/work/shared_runs/p15p/ckptC; do
  name=${tag%%:*}; ck=${tag#*:}
  $PY -m pipeline.cli eval-push --checkpoints $ck --controllers bnn policy --kicks 0.8 1.0 --trials 21 --seeds 3 \
    --preset realtime --output mean --label :$name --out /work/shared_runs/p15p/eval_$name > /work/shared_runs/p15p/eval_$name.log 2>&1
done
echo chain done
