#!/bin/bash
# (run from the worktree; each sed is undone after its test run; breaks.log / breaks2.log hold the results)
# each deliberate break of lagrangian_eig.py and the test that must fail on it
cd /work/wt21d && export PYTHONPATH=$PWD OMP_NUM_THREADS=1
F=learners/models/lagrangian_eig.py
T=tests/learners/test_lagrangian_eig.py
run() {  # name, sed expression, test selector
  cp $F /tmp/a2/orig.py
  sed -i "$2" $F
  if cmp -s $F /tmp/a2/orig.py; then echo "BREAK $1: sed did not change the file"; fi
  echo "=== BREAK $1"
  .venv/bin/python -m pytest "$T" -q -x -k "$3" -p no:cacheprovider 2>&1 | grep -E "passed|failed|Error" | tail -2
  cp /tmp/a2/orig.py $F
}
run tau_not_2 's/tau = 2.0 \/ Vh.square().sum(2)$/tau = 1.9 \/ Vh.square().sum(2)/' "orthonormal"
run lam_no_softplus 's/lam = nn.functional.softplus(raw) + self.eps$/lam = raw + self.eps/' "orthonormal"
run solve_mul 's/y = y \/ lam if inverse else y \* lam/y = y * lam if inverse else y * lam/' "explicit_solve"
run coriolis_tau2 's/grads.append(t.square() \* e \* a \* v - t \* (a \* xb + e \* x))/grads.append(t * e * a * v - t * (a * xb + e * x))/' "coriolis"
run fast_dual_sign 's/xdl.addcmul_(ai, cv, value=-1.0).addcmul_(adi, ta, value=-1.0)/xdl.addcmul_(ai, cv, value=-1.0).addcmul_(adi, ta, value=1.0)/' "inference_path"
run fast_solve_lam 's/                x.div_(lam)$/                x.mul_(lam)/' "inference_path"
run detach_tails 's/padded = torch.cat(\[lam, out\[:, n:\]\], dim=1)/padded = torch.cat([lam, out[:, n:].detach()], dim=1)/' "gradients"
run init_sign 's/        v\[0\] -= alpha$/        v[0] += alpha/' "physical_init or householder"
git diff --stat $F
