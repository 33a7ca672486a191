#!/bin/bash
# survival (learned_value, 30 paired kicks at 0.8 m/s, set 1) against each checkpoint's open-loop k = 25 error
# (as the planner drives it) over 5 variants x 3 training seeds; run from the repository root
G=${G:-/work/runs/p22/grid}
P=()
for s in 0 1 2; do for v in bnn bnn_act bnn_si_act lnn_fd lnn_fd_act; do P+=("$s=$G/s$s/eval.$v"); done; done
for k in 25 50; do
  out=docs/results/p22/grid; [ $k = 50 ] && out=docs/results/p22/grid/k50
  .venv/bin/loco survival-vs-error --push "${P[@]}" --kstep $G/kstep/eval.json --label :H3+mr25 --kick 0.8 --k $k --out $out
done
# the same at 1.0 m/s (eval10.* folders)
P10=()
for s in 0 1 2; do for v in bnn bnn_act bnn_si_act lnn_fd lnn_fd_act; do P10+=("$s=$G/s$s/eval10.$v"); done; done
.venv/bin/loco survival-vs-error --push "${P10[@]}" --kstep $G/kstep/eval.json --label :H3+mr25 --kick 1.0 --k 25 \
  --out docs/results/p22/grid/kick10
