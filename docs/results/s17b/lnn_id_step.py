"""lnn_id training-step cost: the composed joint loss (each term re-runs the network) against the shared-terms
``LNNID.loss`` (one pass), loss + backward, batch 256, default config, one thread, interleaved (old, new, old, new).

    PYTHONPATH=. OMP_NUM_THREADS=1 python docs/results/s17b/lnn_id_step.py
(run inline this way on the shared CPU: old 45.5 / 62.1 ms, new 26.1 / 21.9 ms; same loss value)
"""

import time

import torch

from learners.models.base import DynamicsBatch
from learners.models.lnn import PIN_ROWS
from learners.registry import default_config, make_model

torch.set_num_threads(1)
m = make_model("lnn_id", default_config("lnn_id"))
B = 256
q = torch.randn(B, 18) * 0.1
q[:, 2] += 0.27
qd, u = torch.randn(B, 18), torch.randn(B, 12)
b = DynamicsBatch(q, qd, u, q + 0.02 * qd, qd + 0.05 * torch.randn_like(qd))


def old() -> torch.Tensor:
    return m.fd_loss(b) + m.cfg.id_weight * m.physical_id_loss(b) + m.mass_pin_loss(q[:PIN_ROWS])


for name, f in (("old", old), ("new", lambda: m.loss(b)), ("old", old), ("new", lambda: m.loss(b))):
    for _ in range(3):
        f().backward()
    t = time.perf_counter()
    for _ in range(30):
        m.zero_grad()
        f().backward()
    print(name, (time.perf_counter() - t) / 30 * 1000, "ms")
print(float(old().detach()), float(m.loss(b).detach()))
