"""Inference-speed benchmark of the dynamics variants (``step()`` under ``torch.no_grad``).

``python -m learners.models.bench`` prints one JSON line per (variant, batch) and a summary.
The Lagrangian variants need no autograd at inference (hand-written tangent/adjoint passes),
so all of them run under ``no_grad``. Threads: whatever ``torch.get_num_threads()`` is
(``threads=`` sets it for the run and restores it afterwards).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from typing import Any

import torch

from learners.models.lagrangian import LNNConfig
from learners.models.lnn import GO1_Q_FEATURE_INDEX, LNNCoM
from learners.registry import DYNAMICS_VARIANTS, GO1_ONLY, make_model

DEFAULT_VARIANTS: tuple[str, ...] = DYNAMICS_VARIANTS


CLOCKS: dict[str, Any] = {"wall": time.perf_counter, "cpu": time.process_time}


def _time_once(fn: Any, reps: int, clock: Any = time.perf_counter) -> float:
    """Median seconds per call over ``reps`` back-to-back calls."""
    times = []
    for _ in range(reps):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    times.sort()
    return times[len(times) // 2]


def _reps_for(fn: Any, target_s: float) -> int:
    t0 = time.perf_counter()
    fn()
    dt = max(time.perf_counter() - t0, 1e-6)
    return int(min(max(3, target_s / dt), 2000))


def bench_dynamics(
    batches: Sequence[int] = (1, 256, 4096),
    variants: Sequence[str] = DEFAULT_VARIANTS,
    cfg: LNNConfig | None = None,
    com_cfg: LNNConfig | None = None,
    threads: int | None = None,
    rounds: int = 5,
    round_time: float = 0.1,
    warmup: int = 3,
    dtype: torch.dtype = torch.float32,
    seed: int = 0,
    clock: str = "wall",
) -> list[dict[str, Any]]:
    """Time ``model.step(q, qd, u)`` under ``torch.no_grad`` for every variant and batch size.

    Variants are measured in interleaved rounds (bnn, lnn_fd, ..., bnn, lnn_fd, ...) so that
    load from other processes hits all of them alike; each round times ~``round_time`` seconds
    of back-to-back calls and keeps their median.

    Args:
        batches: batch sizes to time.
        variants: which of :data:`learners.registry.DYNAMICS_VARIANTS` (those in ``GO1_ONLY`` are
            left out when ``cfg`` is not Go1 sized).
        cfg: LNN config for the full-state variants (default: Go1 sizes n_q=18, n_u=12, hidden
            [256, 256], ``GO1_Q_FEATURE_INDEX``); the BNN is built from it (same n_q, n_u,
            hidden, q features).
        com_cfg: config of ``lnn_com`` (default :meth:`LNNCoM.default_config` with cfg's hidden
            and force_hidden).
        threads: ``torch.set_num_threads`` for the run (restored after); ``None`` keeps it.
        rounds: interleaved measurement rounds.
        round_time: seconds of calls per (variant, batch, round).
        warmup: untimed calls per model and batch before the rounds.
        dtype: parameter / input dtype.
        seed: RNG seed for weights and inputs.
        clock: ``"wall"`` (``perf_counter``) or ``"cpu"`` (``process_time``: CPU seconds of this
            process; on a machine shared with other jobs and ``threads=1`` it approximates the
            uncontended time, with more threads it sums them).

    Returns:
        One dict per (variant, batch): ``variant, batch, n_q, n_u, latency_ms`` (best round),
        ``latency_ms_median`` (median round), ``samples_per_s`` (batch / best latency), then a
        final summary dict with ``ratio_lnn_fd_to_bnn`` (throughput ratio at the largest batch,
        from best-round latencies), ``ratio_lnn_fd_to_bnn_paired`` (median over rounds of the
        per-round ratio), the same for the other variants, ``batch``, ``threads``, ``hidden``.
    """
    cfg = cfg or LNNConfig(q_feature_index=GO1_Q_FEATURE_INDEX)
    com_cfg = com_cfg or LNNCoM.default_config(
        hidden=cfg.hidden, force_hidden=cfg.force_hidden, use_force=cfg.use_force, eps=cfg.eps
    )
    old_threads = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    torch.manual_seed(seed)
    if (cfg.n_q, cfg.n_u) != (18, 12):  # the Go1-only variants need the Go1 full state
        variants = [v for v in variants if v not in GO1_ONLY]
    models = {v: make_model(v, com_cfg if v == "lnn_com" else cfg).to(dtype).eval() for v in variants}
    rows: list[dict[str, Any]] = []
    per_round: dict[tuple[str, int], list[float]] = {}
    try:
        with torch.no_grad():
            for b in batches:
                calls = {}
                for v, model in models.items():
                    q = torch.randn(b, model.n_q, dtype=dtype) * 0.3
                    qd = torch.randn(b, model.n_q, dtype=dtype)
                    u = torch.randn(b, model.n_u, dtype=dtype)

                    def call(model: Any = model, q: Any = q, qd: Any = qd, u: Any = u) -> Any:
                        return model.step(q, qd, u)

                    for _ in range(warmup):
                        call()
                    calls[v] = (call, _reps_for(call, round_time))
                for _ in range(rounds):
                    for v, (call, reps) in calls.items():
                        per_round.setdefault((v, b), []).append(_time_once(call, reps, CLOCKS[clock]))
                for v in variants:
                    ts = sorted(per_round[(v, b)])
                    m = models[v]
                    rows.append(
                        {
                            "variant": v,
                            "batch": b,
                            "n_q": m.n_q,
                            "n_u": m.n_u,
                            "latency_ms": ts[0] * 1e3,
                            "latency_ms_median": ts[len(ts) // 2] * 1e3,
                            "samples_per_s": b / ts[0],
                        }
                    )
    finally:
        n_threads = torch.get_num_threads()
        torch.set_num_threads(old_threads)
    big = max(batches)
    summary: dict[str, Any] = {
        "batch": big, "threads": n_threads, "hidden": list(cfg.hidden), "force_hidden": list(cfg.force_hidden),
        "use_force": cfg.use_force, "eps": cfg.eps, "clock": clock,
    }
    if "bnn" in variants:
        best_bnn = min(per_round[("bnn", big)])
        for v in variants:
            if v == "bnn":
                continue
            paired = sorted(a / b for a, b in zip(per_round[("bnn", big)], per_round[(v, big)]))
            summary[f"ratio_{v}_to_bnn"] = best_bnn / min(per_round[(v, big)])
            summary[f"ratio_{v}_to_bnn_paired"] = paired[len(paired) // 2]
    rows.append(summary)
    return rows


def main(argv: Sequence[str] | None = None) -> None:
    """CLI: ``python -m learners.models.bench [--batches 1 256 4096] [--threads N]``."""
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--batches", type=int, nargs="+", default=[1, 256, 4096])
    p.add_argument("--variants", nargs="+", default=list(DEFAULT_VARIANTS))
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--round-time", type=float, default=0.1)
    p.add_argument("--clock", choices=sorted(CLOCKS), default="wall")
    p.add_argument("--hidden", type=int, nargs="+", default=None, help="trunk widths (default 256 256)")
    p.add_argument("--force-hidden", type=int, nargs="+", default=None, help="F_theta widths")
    p.add_argument("--no-force", action="store_true", help="LNNs without F_theta")
    p.add_argument("--eps", type=float, default=None, help="M = L L^T + eps I (0 skips the factorisation)")
    args = p.parse_args(argv)
    kw: dict[str, Any] = {"q_feature_index": GO1_Q_FEATURE_INDEX}
    if args.hidden:
        kw["hidden"] = tuple(args.hidden)
    if args.force_hidden:
        kw["force_hidden"] = tuple(args.force_hidden)
    if args.no_force:
        kw["use_force"] = False
    if args.eps is not None:
        kw["eps"] = args.eps
    cfg = LNNConfig(**kw)
    com_cfg = LNNCoM.default_config(**{k: v for k, v in kw.items() if k != "q_feature_index"})
    rows = bench_dynamics(
        args.batches, args.variants, cfg=cfg, com_cfg=com_cfg, threads=args.threads, rounds=args.rounds,
        round_time=args.round_time, clock=args.clock,
    )
    for row in rows:
        print(json.dumps(row))


if __name__ == "__main__":
    main()
