#!/bin/bash
# eval-push worker: pops "SEED VARIANT TRIALS [KICK]" lines (flock) from queue.txt, then queue10.txt;
# learned MPPI (learned_value, label :H3+mr25) on set 1 (--seed 0); out grid/s<SEED>/eval.<VARIANT> (0.8 m/s)
# or grid/s<SEED>/eval10.<VARIANT> (other kicks); VARIANT "base": the expert and π_θ into grid/base/eval[10]
cd /work/runs/p22/code
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
L="/work/main/.venv/bin/python -m pipeline.cli"
R=/work/runs/p22
pop() { flock $1.lock bash -c "l=\$(head -n1 $1 2>/dev/null); [ -n \"\$l\" ] && sed -i 1d $1; echo \$l"; }
while true; do
  line=$(pop $R/grid/queue.txt); [ -z "$line" ] && line=$(pop $R/grid/queue10.txt)
  if [ -z "$line" ]; then
    if [ -e $R/grid/STOP ]; then break; fi
    sleep 20; continue
  fi
  set -- $line; s=$1; v=$2; n=$3; k=${4:-0.8}
  sfx=""; [ "$k" != 0.8 ] && sfx=10
  t=$(date +%s)
  if [ "$v" = base ]; then
    $L eval-push --checkpoints $R/ckpt --kicks $k --trials $n --seeds 3 --out $R/grid/base/eval$sfx --controllers expert policy
  else
    $L eval-push --checkpoints $R/grid/s$s/ckpt --kicks $k --trials $n --seeds 3 --out $R/grid/s$s/eval$sfx.$v \
      --controllers $v --preset learned_value --label ":H3+mr25"
  fi
  echo "$(date +%T) cell s$s $v $n $k: $(( $(date +%s)-t )) s"
done
echo WORKER_DONE
