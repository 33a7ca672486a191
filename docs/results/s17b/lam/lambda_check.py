"""How close lnn_contact's foot forces lambda are to the logged ground forces, on 4096 test rows of paper17.

    PYTHONPATH=. python docs/results/s17b/lam/lambda_check.py > docs/results/s17b/lam/lambda_check.json
"""

import json

import torch

from learners.dataset import OfflineDataset, dynamics_batch
from learners.store import load_checkpoint

torch.set_num_threads(1)
ds = OfflineDataset.from_archive("/work/shared_runs/s17/paper17")
td = ds.split("test")
td = td[torch.linspace(0, len(td) - 1, 4096).round().long()]
b = dynamics_batch(td, "lnn_contact")
out = {}
for tag, root in (("latent", "/work/shared_runs/s17/ckpt/lnn_contact"),
                  ("supervised", "/work/shared_runs/s17b/ckpt_lam/lnn_contact")):
    rows = []
    for ver in range(3):
        m = load_checkpoint(f"{root}/{ver}").build().eval()
        with torch.no_grad():
            lam = m.contact_forces(b.q, b.qd, b.u)[0].flatten(1)
        fz, lz = b.foot_force[:, 2::3], lam[:, 2::3]
        rows.append({"contact_force_loss": float(((lam - b.foot_force) / m.lambda_scale).square().mean()),
                     "fz_rmse_N": float((lz - fz).square().mean().sqrt()),
                     "fz_corr": float(torch.corrcoef(torch.stack([lz.flatten(), fz.flatten()]))[0, 1])})
    out[tag] = {k: {"mean": float(torch.tensor([r[k] for r in rows]).mean()),
                    "std": float(torch.tensor([r[k] for r in rows]).std(unbiased=False))} for k in rows[0]}
out["quarter_weight_N"] = float(m.lambda_scale)
out["logged_fz_std_N"] = float(b.foot_force[:, 2::3].std())
print(json.dumps(out, indent=1))
