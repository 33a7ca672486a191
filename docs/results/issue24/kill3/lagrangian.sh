#!/bin/bash
# hand-applied lagrangian step__mutmut_8 (n > 1 -> n > 2) against the PD sub-step scheme test
cd /work/wt24
F=learners/models/lagrangian.py
T=tests/learners/test_action_input.py
.venv/bin/python docs/results/issue24/kill3/apply.py $F step "n > 1 and" "n > 2 and" || exit 1
out=$(PYTHONPATH=$PWD OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python -m pytest $T -k substep_terms -q -p no:cacheprovider --no-header 2>&1)
echo "step_8: $(echo "$out" | tail -1) | $(echo "$out" | grep -E '^(FAILED|E  .*Mismatched)' | head -2 | tr '\n' ' ')"
git checkout -q $F
