#!/bin/bash
# (run from the worktree; each sed is undone after its test run; breaks.log / breaks2.log hold the results)
cd /work/wt21d && export PYTHONPATH=$PWD OMP_NUM_THREADS=1
F=learners/models/lagrangian_eig.py
T=tests/learners/test_lagrangian_eig.py
run() {
  cp $F /tmp/a2/orig.py
  sed -i "$2" $F
  if cmp -s $F /tmp/a2/orig.py; then echo "BREAK $1: sed did not change the file"; fi
  echo "=== BREAK $1"
  .venv/bin/python -m pytest "$T" -q -x -k "$3" -p no:cacheprovider 2>&1 | grep -E "passed|failed|Error" | tail -2
  cp /tmp/a2/orig.py $F
}
run detach_tails 's/padded = torch.cat(\[lam, out\[:, n:\]\], dim=1)/padded = torch.cat([lam, out[:, n:].detach()], dim=1)/' "gradients"
run init_tails_halved 's/        out.append(v\[1:\])$/        out.append(0.5 * v[1:])/' "physical_init"
run init_tails_halved2 's/        out.append(v\[1:\])$/        out.append(0.5 * v[1:])/' "householder"
run fast_adjoint_tau2 's/torch.mul(ai, (t \* t \* e \* a), out=g)/torch.mul(ai, (t * e * a), out=g)/' "inference_path"
git diff --stat $F
