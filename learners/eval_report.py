"""Outputs of ``loco eval-dynamics``: CSV files, figures, the seed summaries and the claims checked."""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from learners.physics_eval import OOD_POSES


def _read_curve(path: Path) -> list[dict[str, float]]:
    f = path / "metrics.csv"
    if not f.is_file():
        return []
    with open(f) as fh:
        return [{k: float(v) for k, v in row.items() if v not in ("", None)} for row in csv.DictReader(fh)]


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    if not rows:
        return
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def _mean(xs: list[float]) -> float:
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return float(np.mean(xs)) if xs else float("nan")


def _logy(ax: Any) -> None:
    """Log y-axis when the axis holds positive data (an all-NaN panel stays linear)."""
    ys = [y for line in ax.get_lines() for y in np.asarray(line.get_ydata(), float) if math.isfinite(y) and y > 0]
    if ys:
        ax.set_yscale("log")


def _figures(out: Path, curves: dict[tuple[str, int], list[dict[str, float]]], kstep: list[dict[str, Any]],
             se: list[dict[str, Any]]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    made = []
    colors: dict[str, Any] = {}

    def color(v: str) -> Any:
        if v not in colors:
            colors[v] = f"C{len(colors)}"
        return colors[v]

    fig, ax = plt.subplots(figsize=(6, 4))
    for (v, s), rows in sorted(curves.items()):
        it = [r["iteration"] for r in rows if r.get("val_loss_norm", 0) > 0]
        y = [r["val_loss_norm"] for r in rows if r.get("val_loss_norm", 0) > 0]
        if it:
            ax.plot(it, y, color=color(v), alpha=0.8, label=v if s == min(ss for vv, ss in curves if vv == v) else None)
    _logy(ax)
    ax.set_xlabel("iteration")
    ax.set_ylabel("normalised validation dynamics loss")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "loss_curves.png", dpi=120)
    plt.close(fig)
    made.append("loss_curves.png")

    with_obs = any("obs_err" in r for r in kstep)
    metrics = ("base_pos_err_mean", "base_rot_err", "state_err_mean", *(("obs_err",) if with_obs else ()))
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.4 * len(metrics), 4))
    for metric, ax in zip(metrics, axes):
        by: dict[str, dict[float, list[float]]] = defaultdict(lambda: defaultdict(list))
        for r in kstep:
            by[r.get("model", r["variant"])][r["k"]].append(r.get(metric, float("nan")))
        for v, d in by.items():
            ks = sorted(d)
            ys = [_mean(d[k]) for k in ks]
            if any(math.isfinite(y) for y in ys):
                ax.plot(ks, ys, "o-", color=color(v), label=v)
        ax.set_xlabel("k (steps)")
        ax.set_ylabel(metric)
        _logy(ax)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(out / "kstep_error.png", dpi=120)
    plt.close(fig)
    made.append("kstep_error.png")

    if se:
        se_metrics = ("test_one_step_err", "state_err_k",
                      *(("test_one_step_obs_err", "obs_err_k") if any("obs_err_k" in r for r in se) else ()))
        fig, axes = plt.subplots(1, len(se_metrics), figsize=(5 * len(se_metrics), 4))
        for metric, ax in zip(se_metrics, axes):
            by2: dict[str, dict[int, list[float]]] = defaultdict(lambda: defaultdict(list))
            for r in se:
                by2[r["variant"]][r["n_train"]].append(r.get(metric, float("nan")))
            for v, d in by2.items():
                ns = sorted(d)
                ax.plot(ns, [_mean(d[n]) for n in ns], "o-", color=color(v), label=v)
            ax.set_xscale("log")
            _logy(ax)
            ax.set_xlabel("training transitions")
            ax.set_ylabel(metric)
            ax.grid(True, which="both", alpha=0.3)
        axes[0].legend()
        fig.tight_layout()
        fig.savefig(out / "sample_efficiency.png", dpi=120)
        plt.close(fig)
        made.append("sample_efficiency.png")
    return made


def _mean_std(xs: list[float]) -> dict[str, float]:
    """Mean and std (ddof 0) over the finite values, and how many there were."""
    ys = [x for x in xs if x is not None and math.isfinite(x)]
    return {"mean": float(np.mean(ys)) if ys else float("nan"), "std": float(np.std(ys)) if ys else float("nan"),
            "n": float(len(ys))}


def summarise(kstep: list[dict[str, Any]], physics: list[dict[str, Any]],
              se: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean +- std over seeds: k-step metrics per (variant, k), physics metrics per variant, sample
    efficiency per (variant, n_train)."""
    out: dict[str, Any] = {"kstep": {}, "physics": {}, "sample_efficiency": {}}
    def name(r: dict[str, Any]) -> str:
        return r.get("model", r["variant"])

    for r in kstep:
        key = f"{name(r)}/k{int(r['k'])}"
        if key in out["kstep"]:
            continue
        rows = [x for x in kstep if name(x) == name(r) and x["k"] == r["k"]]
        out["kstep"][key] = {m: _mean_std([x.get(m, float("nan")) for x in rows])
                             for m in ("state_err_mean", "state_err_median", "diverged", "state_err",
                                       "base_pos_err_mean", "base_pos_err_median", "base_pos_err", "base_rot_err",
                                       "joint_rmse", "obs_err")}
    for v in sorted({name(r) for r in physics}):
        rows = [x for x in physics if name(x) == v]
        keys = [k for k in rows[0] if k not in ("variant", "model", "seed", "version")]
        out["physics"][v] = {k: _mean_std([x.get(k, float("nan")) for x in rows]) for k in keys}
    for r in se:
        key = f"{r['variant']}/{r['n_train']}"
        if key in out["sample_efficiency"]:
            continue
        rows = [x for x in se if x["variant"] == r["variant"] and x["n_train"] == r["n_train"]]
        out["sample_efficiency"][key] = {m: _mean_std([x.get(m, float("nan")) for x in rows])
                                         for m in ("test_one_step_err", "state_err_k", "test_one_step_obs_err",
                                                   "obs_err_k")}
    return out


def _claims(kstep: list[dict[str, Any]], se: list[dict[str, Any]],
            physics: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """The paper's / the issue's claims checked against the numbers (means over seeds)."""
    def at(v: str, k: int, metric: str) -> float:
        return _mean([r.get(metric, float("nan")) for r in kstep if r["variant"] == v and r["k"] == k])

    out: dict[str, Any] = {}
    b, f = at("bnn", 25, "state_err"), at("lnn_fd", 25, "state_err")
    if math.isfinite(b) and math.isfinite(f) and b > 0:
        red = 1 - f / b
        out["lnn_fd_vs_bnn_25_step"] = {"bnn_state_err": b, "lnn_fd_state_err": f, "reduction": red,
                                         "claim": ">= 0.40", "holds": bool(red >= 0.4)}
        bp, fp = at("bnn", 25, "base_pos_err"), at("lnn_fd", 25, "base_pos_err")
        out["lnn_fd_vs_bnn_25_step"]["base_pos_reduction"] = 1 - fp / bp if bp > 0 else float("nan")
    variants = sorted({r["variant"] for r in kstep})
    if math.isfinite(b) and b > 0:
        out["vs_bnn_25_step"] = {v: {"state_err": at(v, 25, "state_err"), "ratio_to_bnn": at(v, 25, "state_err") / b,
                                     "diverged": at(v, 25, "diverged")} for v in variants}
    m_err = _mean([r.get("mass_rel_frob", float("nan")) for r in (physics or []) if r["variant"] == "lnn_fd"])
    if math.isfinite(b) and math.isfinite(f) and b > 0:
        out["lnn_fd_within_10pct_of_bnn_and_M_err"] = {
            "ratio_to_bnn": f / b, "mass_rel_frob": m_err, "claim": "ratio <= 1.10 and M error <= 0.5",
            "holds": bool(f / b <= 1.1 and math.isfinite(m_err) and m_err <= 0.5)}
    c = at("lnn_contact", 25, "state_err")
    if math.isfinite(b) and math.isfinite(c) and b > 0:
        out["lnn_contact_vs_bnn_25_step"] = {"bnn_state_err": b, "lnn_contact_state_err": c, "reduction": 1 - c / b,
                                              "claim": ">= 0.40 (the paper's claim, the moonshot)",
                                              "holds": bool(1 - c / b >= 0.4)}
    obs_ks = sorted({int(r["k"]) for r in kstep if r["variant"] == "bnn_obs"})
    if obs_ks and any(r["variant"] == "bnn" for r in kstep):
        out["bnn_obs_vs_bnn_on_observation"] = {
            "metric": "obs_err: RMS over the dynamic observation columns of (pred - logged)/std, both models",
            **{f"k{k}": {"bnn": at("bnn", k, "obs_err"), "bnn_obs": at("bnn_obs", k, "obs_err"),
                         "ratio_bnn_obs_to_bnn": at("bnn_obs", k, "obs_err") / at("bnn", k, "obs_err"),
                         "bnn_obs_diverged": at("bnn_obs", k, "diverged")} for k in obs_ks}}
    ids = [r for r in kstep if r["variant"] == "lnn_id" and r["k"] == 25]
    if ids:
        bounded = [1 - r["diverged"] for r in ids]
        out["lnn_id_bounded_25_step"] = {"bounded_fraction_mean": float(np.mean(bounded)),
                                         "bounded_fraction_min": float(np.min(bounded)), "claim": ">= 0.95",
                                         "holds": bool(np.min(bounded) >= 0.95)}
    if se:
        def err(v: str, n: int, metric: str = "test_one_step_err") -> float:
            return _mean([r.get(metric, float("nan")) for r in se if r["variant"] == v and r["n_train"] == n])

        ns = sorted({r["n_train"] for r in se})
        n_max = ns[-1]
        target = err("bnn", n_max)
        smaller = [n for n in ns if n <= n_max / 10]
        if smaller and math.isfinite(target):
            n10 = smaller[-1]
            e10 = err("lnn_fd", n10)
            out["lnn_fd_tenth_data"] = {"bnn_n": n_max, "bnn_err": target, "lnn_fd_n": n10, "lnn_fd_err": e10,
                                        "holds": bool(math.isfinite(e10) and e10 <= target)}
        reach: dict[str, Any] = {}
        for metric in ("test_one_step_err", "state_err_k", "test_one_step_obs_err", "obs_err_k"):
            t = err("bnn", n_max, metric)
            reach[metric] = {"bnn_full_data": t, **{
                v: next((n for n in ns if err(v, n, metric) <= t), None)
                for v in sorted({r["variant"] for r in se})}}
        out["smallest_n_reaching_bnn_full_data"] = reach
    return out


def act_claims(paired: list[dict[str, Any]], kstep: list[dict[str, Any]], se: list[dict[str, Any]],
               physics: list[dict[str, Any]], lnn: str = "lnn_fd_act", mlp: str = "bnn_act") -> dict[str, Any]:
    """Issue 21's claims for the action-fed pair: ``lnn`` at least 20 % below ``mlp`` at k = 50 and 100 with
    the episode-bootstrap CI of the difference excluding 0, at every pair of step budgets scored; the
    accuracy factor ``mlp / lnn`` (the paper's 2-10x); the data ``lnn`` needs to reach ``mlp``'s full-data
    k = 25 error (the paper's 10x; the goal 1/3); its mass-matrix error in and out of distribution."""
    out: dict[str, Any] = {}
    margin = {}
    for r in paired:
        a, b = r["a"], r["b"]
        if a.split("#")[0] != lnn or b.split("#")[0] != mlp or r["k"] not in (25, 50, 100):
            continue
        margin[f"{a} vs {b} k{r['k']}"] = {
            "diff": r["diff"], "ci": [r["diff_lo"], r["diff_hi"]], "rel": r["rel"],
            "rel_ci": [r["rel_lo"], r["rel_hi"]],
            "mean_lnn": r["mean_a"], "mean_mlp": r["mean_b"], "accuracy_factor": r["mean_b"] / r["mean_a"],
            "holds_20pct": bool(r["rel"] <= -0.2 and r["diff_hi"] < 0), "ci_excludes_zero": r["excludes_zero"]}
    if margin:
        out[f"{lnn}_vs_{mlp}"] = {"claim": f"{lnn} >= 20 % below {mlp} at k = 50 and 100, CI of the difference "
                                           "excluding 0 (state_err_mean, episode bootstrap)", "pairs": margin}
    if se:
        def err(v: str, n: int) -> float:
            return _mean([r.get("state_err_k", float("nan")) for r in se if r["variant"] == v and r["n_train"] == n])

        ns = sorted({r["n_train"] for r in se if r["variant"] == lnn})
        nm = sorted({r["n_train"] for r in se if r["variant"] == mlp})
        if ns and nm:
            target = err(mlp, nm[-1])
            reach = next((n for n in ns if err(lnn, n) <= target), None)
            out[f"{lnn}_data_to_reach_{mlp}_full_data_k25"] = {
                "mlp_n": nm[-1], "mlp_state_err_k25": target, "lnn_n": reach,
                "lnn_by_n": {str(n): err(lnn, n) for n in ns}, "mlp_by_n": {str(n): err(mlp, n) for n in nm},
                "fraction": (reach / nm[-1]) if reach else None,
                "holds_third": bool(reach is not None and reach <= nm[-1] / 3),
                "holds_tenth": bool(reach is not None and reach <= nm[-1] / 10)}
    rows = [r for r in physics if r.get("model", r["variant"]) == lnn]
    if rows:
        test = _mean([r["mass_rel_frob"] for r in rows])
        ood = {p: _mean([r.get(f"ood_{p}_mass_rel_frob", float("nan")) for r in rows]) for p in OOD_POSES}
        out[f"{lnn}_mass_matrix"] = {"test_rel_frob": test, "ood_rel_frob": ood,
                                     "claim": "<= 0.3 on test states, <= 0.5 on the OOD poses",
                                     "holds": bool(test <= 0.3 and all(v <= 0.5 for v in ood.values()))}
    return out



__all__ = ["act_claims", "summarise"]
