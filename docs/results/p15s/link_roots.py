"""Per-seed checkpoint roots ckpt_s<k>/ for eval-push: symlinks to the seed's dynamics version dirs in
ckpt_all/ and to the shared estimator, actuator and dreamer of p15/ckpt."""
import json
import sys
from pathlib import Path

S = Path("/work/shared_runs/p15s")
SHARED = Path("/work/shared_runs/p15/ckpt")
for k in (0, 1, 2):
    root = S / f"ckpt_s{k}"
    root.mkdir(exist_ok=True)
    for h in ("estimator", "actuator", "dreamer"):
        if not (root / h).exists():
            (root / h).symlink_to(SHARED / h)
    for m in sorted((S / "ckpt_all").glob("*/*/manifest.json")):
        c = json.loads(m.read_text())["config"]
        if int(c.get("seed", 0)) != k or c.get("max_transitions") is not None:
            continue
        v = m.parent.parent.name
        d = root / v
        d.mkdir(exist_ok=True)
        if not (d / "0").exists():
            (d / "0").symlink_to(m.parent)
        print(k, v, "->", m.parent, file=sys.stderr)
