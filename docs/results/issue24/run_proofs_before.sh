#!/bin/bash
# The same breaks against the tests as they were before the mends (/work/wt24-before: 43e600a), for
# contrast: P1, P2 (no batches) and P3a (P3b's option did not exist then).
set -u
cd /work/wt24-before
export OMP_NUM_THREADS=1 PYTHONPATH=$PWD CI=
PY="nice -n 15 .venv/bin/python -m pytest -q -p no:cacheprovider -x --no-header -rN"
PYF="nice -n 15 .venv/bin/python -m pytest -q -p no:cacheprovider --no-header"
say() { echo; echo "=== $*"; }
restore() { git checkout -q -- . ; git diff --quiet || { echo "RESTORE FAILED"; exit 1; }; }
LNN_TESTS="tests/learners/test_lagrangian.py::test_grad_mode_and_inference_mode_agree tests/learners/test_physical_lnn.py::test_substeps_compose_the_step_and_converge tests/learners/test_lagrangian.py::test_inference_path_float32_go1_size_matches_autograd"
TRUNC="tests/pipeline/test_archive_truncation.py::test_truncation_at_many_offsets"
SEC="tests/reliability/test_security.py::test_mtls_router_admits_only_clients_with_a_ca_signed_certificate tests/reliability/test_security.py::test_usrpwd_router_keeps_out_clients_without_valid_credentials"

say "P1 clean"; $PYF $LNN_TESTS; echo "rc=$?"
say "P1 break: qdd x1.5 on the inference path (forward_dynamics and step)"
sed -i 's/return self._forward_dynamics_t(q, qd, u, route).clone(memory_format=torch.contiguous_format)/return self._forward_dynamics_t(q, qd, u, route).clone(memory_format=torch.contiguous_format) * 1.5/; s/                qdd = self._forward_dynamics_t(q, qd, u, self.cfg.solve)/                qdd = 1.5 * self._forward_dynamics_t(q, qd, u, self.cfg.solve)/' learners/models/lagrangian.py
git diff --stat; git diff | grep '^[-+] ' ; $PYF $LNN_TESTS 2>&1 | grep -E "passed|failed|^FAILED"; echo "rc=${PIPESTATUS[0]}"; restore

say "P2 clean"; $PYF $TRUNC; echo "rc=$?"
say "P2 break: a lenient reader returns no batches"
python3 - <<'PY'
from pathlib import Path
p = Path("pipeline/archive/reader.py"); s = p.read_text()
old = "        for record in self.iter_batch_records(collectors):\n            yield record.header, record.batch\n"
assert old in s
p.write_text(s.replace(old, "        if not self.strict:\n            return\n" + old))
PY
git diff | grep '^[-+] '; $PYF $TRUNC 2>&1 | grep -E "passed|failed|^E  .*assert" | head -4; restore
say "P3 clean (the good-credential clients and each stranger's control connect)"; $PYF $SEC; echo "rc=$?"
say "P3 break a: the stranger's plain client dials a port nothing listens on (a broken config, not a refusal)"
sed -i 's/    conf = plain_config("peer", connect=\[endpoint\])/    conf = plain_config("peer", connect=[endpoint.rsplit(":", 1)[0] + ":1"])/' tests/reliability/test_security.py
git diff | grep '^[-+] '; $PYF $SEC 2>&1 | grep -E "passed|failed|AssertionError: control|^E  " | head -6; restore
