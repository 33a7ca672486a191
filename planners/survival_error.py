"""``loco survival-vs-error``: does a model's open-loop accuracy reach the closed loop?

Joins two measurements of the same checkpoints: the planner's push survival (``loco eval-push``,
one ``--out`` folder per training seed: its ``push.json``) and each model's open-loop k-step state
error (``loco eval-dynamics``'s ``eval.json``, the seeds' roots as ``--budget-roots``), then gives
the Spearman ρ (with its p) over every (variant, training seed) point and over the variants' means
(:func:`planners.push_report.rank_correlation_points`). A negative ρ: lower error, higher survival.

The error is read the way the planner drives the model (``--drive planner``): a torque-fed model
(bnn, lnn_fd) turned by an actuator from the action (eval-dynamics' ``actuator`` rows, the exact PD
law; the planner itself uses the learned actuator net), an action-fed one (bnn_act, lnn_fd_act) from
the action; ``--drive input`` takes the open-loop logged-input rows instead.

Writes ``survival_vs_error.json`` and ``survival_vs_error.png`` into ``--out`` (each renamed into place
when complete; the other files of the folder are left alone); ``loco report`` shows them when they sit
in the run's ``eval/``.

Example::

    loco survival-vs-error --push 0=runs/g/s0/eval 1=runs/g/s1/eval 2=runs/g/s2/eval \\
        --kstep runs/g/kstep/eval.json --label :H3+mr25 --kick 0.8 --k 25 --out runs/g/eval
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pipeline.cliutil import atomic_path, entry_point, parse, writable_dir
from pipeline.errors import UserError
from planners import push_report

Drive = Literal["planner", "input"]


@dataclass(frozen=True)
class SurvivalErrorConfig:
    """Correlate closed-loop push survival with open-loop k-step error over variants and training seeds."""

    push: tuple[str, ...]
    """``SEED=DIR`` per training seed: DIR is an ``eval-push --out`` folder (its ``push.json``) whose
    planners ran on that seed's checkpoints; a seed may be named more than once (rows are merged)."""
    kstep: Path
    """``loco eval-dynamics``'s ``eval.json`` (or its folder) with the k-step rows of those checkpoints."""
    out: Path
    """Output folder (``survival_vs_error.json`` / ``.png``)."""
    label: str = ":H3+mr25"
    """The planner rows taken: controller ``<variant><label>`` (``--label`` of eval-push)."""
    kick: float = 0.8
    """Kick size (m/s) whose survival is used."""
    k: int = 25
    """Horizon of the open-loop error (the ``--value-steps`` N of ``model-rollout``)."""
    drive: Drive = "planner"
    """Which error rows: ``planner`` (torque-fed models through the actuator, action-fed from the
    action: how the planner turns them) or ``input`` (every model open loop on its logged input)."""


def parse_push(items: tuple[str, ...]) -> dict[int, list[Path]]:
    """``("0=DIR", ...)`` -> ``{0: [DIR, ...]}``; one line of error for anything else."""
    out: dict[int, list[Path]] = {}
    for item in items:
        seed, sep, folder = item.partition("=")
        if not sep or not folder or not seed.strip().lstrip("-").isdigit():
            raise UserError(f"--push {item!r}: expected SEED=DIR (e.g. 0=runs/g/s0/eval)")
        out.setdefault(int(seed), []).append(Path(folder))
    if not out:
        raise UserError("--push: name at least one SEED=DIR")
    return out


def planner_rows(folders: list[Path], label: str, kick: float) -> list[dict[str, Any]]:
    """The ``<variant><label>`` rows at ``kick`` of the folders' ``push.json``, renamed to the variant."""
    rows: list[dict[str, Any]] = []
    for folder in folders:
        path = folder / "push.json" if folder.is_dir() else folder
        if not path.is_file():
            raise UserError(f"{path}: no push.json (run `loco eval-push --out {folder}` first)")
        try:
            loaded = push_report.load_rows(path)
        except (ValueError, json.JSONDecodeError) as err:
            raise UserError(f"{path}: unreadable eval-push rows ({err})") from None
        for r in loaded:
            name = str(r["controller"])
            if name.endswith(label) and ":" not in name[: len(name) - len(label)] and \
                    math.isclose(float(r["kick"]), kick):
                rows.append({**r, "controller": name[: len(name) - len(label)]})
    return rows


def kstep_rows(path: Path) -> list[dict[str, Any]]:
    """The k-step rows of an ``eval-dynamics`` ``eval.json`` (or its folder)."""
    path = path / "eval.json" if path.is_dir() else path
    try:
        rows = json.loads(path.read_text())["kstep"]
    except FileNotFoundError:
        raise UserError(f"{path}: no eval-dynamics eval.json") from None
    except (ValueError, KeyError, TypeError) as err:
        raise UserError(f"{path}: not an eval-dynamics eval.json ({err})") from None
    if not isinstance(rows, list) or any(not {"variant", "seed", "k", "state_err"} <= set(r) for r in rows):
        raise UserError(f"{path}: k-step rows need variant, seed, k and state_err")
    return rows


def errors_at(rows: list[dict[str, Any]], k: int, drive: Drive) -> dict[tuple[str, int], float]:
    """``(variant, seed) -> state error`` at horizon ``k``; with ``planner`` a model's ``actuator``
    row replaces its ``input`` row where it has one (the torque-fed models)."""
    at_k = [r for r in rows if int(float(r["k"])) == k]
    if not at_k:
        raise UserError(f"no k-step rows at k = {k} (eval-dynamics --horizons must include it)")
    out: dict[tuple[str, int], float] = {}
    for want in ("input", "actuator") if drive == "planner" else ("input",):
        seen: dict[tuple[str, int], str] = {}
        for r in at_k:
            if str(r.get("drive", "input")) == want:
                key = (str(r["variant"]), int(float(r["seed"])))
                if key in seen:
                    raise UserError(f"two k = {k} rows for {key[0]} seed {key[1]} (budgets {seen[key]!r} and "
                                    f"{r.get('budget', '')!r}): evaluate one checkpoint per (variant, seed)")
                seen[key] = str(r.get("budget", ""))
                out[key] = float(r["state_err"])
    return out


def figure(result: dict[str, Any], path: Path) -> Path:
    """Survival against k-step error: one colour per variant, one point per training seed, the
    variant means as open circles; ρ and p in the title."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    names = result["variants"]["variants"]
    colours = {n: plt.get_cmap("tab10")(i % 10) for i, n in enumerate(names)}
    for q in result["points"]:
        ax.scatter(q["error"], q["mean_survival"], color=colours[q["variant"]], s=28)
    for n, e, s in zip(names, result["variants"]["error"], result["variants"]["mean_survival"], strict=True):
        ax.scatter(e, s, facecolors="none", edgecolors=colours[n], s=140, linewidths=1.6, label=n)
    ax.set_xscale("log")
    ax.set_xlabel(f"open-loop state error at k = {result['k']} (normalised, eval-dynamics)")
    ax.set_ylabel(f"survival after a {result['kick']:g} m/s kick")
    ax.set_ylim(-0.03, 1.03)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    ax.set_title(f"points: Spearman ρ {result['spearman_rho']:.2f} (p {result['p_value']:.2g}, n {result['n']}); "
                 f"variants: ρ {result['variants']['spearman_rho']:.2f} (n {result['variants']['n']})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120, format="png")
    plt.close(fig)
    return path


def correlate(cfg: SurvivalErrorConfig) -> dict[str, Any]:
    """The joined points and both Spearman ρ (the JSON written to ``--out``)."""
    if cfg.k < 1:
        raise UserError("--k must be >= 1")
    runs = {seed: planner_rows(folders, cfg.label, cfg.kick) for seed, folders in parse_push(cfg.push).items()}
    errors = errors_at(kstep_rows(cfg.kstep), cfg.k, cfg.drive)
    result = push_report.rank_correlation_points(runs, errors)
    if result["n"] < 3:
        raise UserError(f"only {result['n']} (variant, seed) points have both a `{cfg.label}` row at kick {cfg.kick:g} "
                        f"and a k = {cfg.k} error; need 3")
    missing = sorted({(n, s) for s, rows in runs.items() for n in {r["controller"] for r in rows}} - set(errors))
    if missing:
        print(f"loco survival-vs-error: warning: no k = {cfg.k} error for {missing}; left out", file=sys.stderr)
    for q in result["points"]:
        (r,) = [r for r in runs[q["seed"]] if r["controller"] == q["variant"]][:1] or [{}]
        q["n_trials"] = int(r.get("n", 0))
    result.update(k=cfg.k, kick=cfg.kick, label=cfg.label, drive=cfg.drive, left_out=[list(m) for m in missing])
    return result


@entry_point("loco survival-vs-error")
def main(argv: list[str]) -> int:
    """Write the JSON and the figure; print the two ρ as one JSON line."""
    cfg = parse(SurvivalErrorConfig, argv, "loco survival-vs-error")
    writable_dir(cfg.out)  # an unwritable --out fails before the work
    result = correlate(cfg)
    cfg.out.mkdir(parents=True, exist_ok=True)
    with atomic_path(cfg.out / "survival_vs_error.png") as tmp:
        figure(result, tmp)
    with atomic_path(cfg.out / "survival_vs_error.json") as tmp:
        tmp.write_text(json.dumps(result, indent=1))
    print(json.dumps({"spearman_rho": result["spearman_rho"], "p_value": result["p_value"], "n": result["n"],
                      "variants_rho": result["variants"]["spearman_rho"], "variants_p": result["variants"]["p_value"],
                      "out": str(cfg.out)}))
    return 0
