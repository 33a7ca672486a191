"""Held-out errors of dreamer heads on the archive(s) they were (or were not) trained on.

Usage (from the repository root, ``PYTHONPATH=$PWD``)::

    python docs/results/p15p/value_eval.py --archive /work/shared_runs/p15/pushA \
        --extra /work/shared_runs/p15p/planA --dreamer old=/work/shared_runs/p15/ckpt2/dreamer \
        --dreamer new=/work/shared_runs/p15p/ckptR/dreamer --out docs/results/p15p/value_eval.json

The data set is built exactly as ``loco learn ARCHIVE --extra-archives EXTRA`` builds it, so the
train / val / test split is the one the retrained dreamer saw (the first archive's episodes keep the
split the old dreamer saw). Rows: the held-out (val + test) rows of each source. Value target: the
discounted Monte-Carlo return G_t (γ of the heads), without bootstrap, over rows whose return is
known to within γ^200 = 0.13 of the tail: rows of trajectories that terminate, and rows at least 200
steps before the end of a truncated one. Metrics per (model, source): ``value_nmse`` =
mean((V − G)²) / var(G) (1 = no better than the mean; the same normaliser for both models),
``value_corr`` (Pearson), ``reward_nmse`` = mean((r̂ − r)²) / var(r) on every held-out row, and
``policy_mse`` (normalised by the action std of the first archive's training split).
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import numpy as np
import torch

from learners.dataset import split_state
from learners.heads import discounted_returns, obs_context
from learners.learn import LearnConfig, extra_prefix, load_dataset
from learners.store import load_checkpoint

TAIL = 200


def exact_rows(episode: np.ndarray, terminated: np.ndarray) -> np.ndarray:
    """Bool (N,): rows whose undiscounted-bootstrap return is accurate (see the module docstring)."""
    n = len(episode)
    ok = np.zeros(n, dtype=bool)
    bounds = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1], True])
    for a, b in itertools.pairwise(bounds):
        if terminated[b - 1]:
            ok[a:b] = True
        else:
            ok[a:max(a, b - TAIL)] = True
    return ok


@torch.no_grad()
def evaluate(heads: torch.nn.Module, td, rows: torch.Tensor, value_rows: torch.Tensor, target: torch.Tensor,
             act_std: torch.Tensor) -> dict[str, float]:
    out: dict[str, float] = {}
    for name, idx in (("value", value_rows), ("reward", rows), ("policy", rows)):
        preds, refs = [], []
        for chunk in torch.split(idx, 4096):
            b = td[chunk]
            q, qd = split_state(b["state"])
            prev, phase = obs_context(b["observation"])
            if name == "value":
                preds.append(heads.value(q, qd, b["command"], prev, phase))
                refs.append(target[chunk])
            elif name == "reward":
                preds.append(heads.reward(q, qd, b["action"], b["command"], prev, phase))
                refs.append(b["next", "reward"].reshape(-1))
            else:
                preds.append(((heads.policy(b["observation"]) - b["policy_action"]) / act_std).square().mean(-1))
                refs.append(torch.zeros(len(chunk)))
        p, r = torch.cat(preds).double(), torch.cat(refs).double()
        if name == "policy":
            out["policy_mse"] = float(p.mean())
            continue
        out[f"{name}_nmse"] = float((p - r).square().mean() / r.var())
        out[f"{name}_mse"] = float((p - r).square().mean())
        out[f"{name}_corr"] = float(torch.corrcoef(torch.stack([p, r]))[0, 1])
        out[f"{name}_rows"] = len(r)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--archive", type=Path, required=True)
    ap.add_argument("--extra", type=Path, action="append", default=[])
    ap.add_argument("--dreamer", action="append", required=True, help="NAME=CHECKPOINT_DIR")
    ap.add_argument("--out", type=Path)
    a = ap.parse_args()
    torch.set_num_threads(1)
    ds = load_dataset(LearnConfig(archive=a.archive, extra_archives=tuple(a.extra)))
    td = ds.td
    models = {}
    for spec in a.dreamer:
        name, path = spec.split("=", 1)
        ck = load_checkpoint(Path(path))
        models[name] = (ck.build().eval(), f"{ck.manifest.variant}/{ck.manifest.version} {path}")
    gamma = next(iter(models.values()))[0].cfg.gamma
    target = discounted_returns(td["next", "reward"].reshape(-1), td["episode"], td["next", "terminated"].reshape(-1),
                                gamma).float()
    exact = torch.as_tensor(exact_rows(td["episode"].numpy(), td["next", "terminated"].reshape(-1).numpy()))
    prefixes = {f"{extra_prefix(e)}." for e in a.extra}
    extra_ids = torch.tensor([i for i, c in enumerate(ds.collectors) if any(c.startswith(p) for p in prefixes)])
    is_extra = torch.isin(td["collector"], extra_ids)
    first_train = ds.index["train"][~is_extra[ds.index["train"]]]
    act_std = td["policy_action"][first_train].std(0).clamp_min(1e-3)
    held = torch.cat([ds.index["val"], ds.index["test"]])
    sources = {a.archive.name: held[~is_extra[held]]}
    for e in a.extra:
        ids = torch.tensor([i for i, c in enumerate(ds.collectors) if c.startswith(f"{extra_prefix(e)}.")])
        sources[e.name] = held[torch.isin(td["collector"][held], ids)]
    results = []
    for src, rows in sources.items():
        value_rows = rows[exact[rows]]
        eps = int(torch.unique(td["episode"][rows]).numel())
        for name, (heads, origin) in models.items():
            row = {"model": name, "checkpoint": origin, "source": src, "episodes": eps,
                   **evaluate(heads, td, rows, value_rows, target, act_std)}
            results.append(row)
            print(json.dumps(row), flush=True)
    if a.out is not None:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = a.out.with_name(f".{a.out.name}.tmp")
        tmp.write_text(json.dumps(results, indent=1))
        tmp.replace(a.out)


if __name__ == "__main__":
    main()
