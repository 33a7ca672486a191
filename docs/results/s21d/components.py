"""Where the inference time of one ``step()`` goes: lnn_fd (Cholesky), lnn_diag (eigh) and lnn_eig
(P, Lambda from the head), batch 4096, one thread, CPU clock, interleaved rounds.

For each model: the whole ``step`` (no grad, inference path), the Euler-Lagrange terms alone (trunk,
tangent and adjoint passes with the kinetic terms: ``c + g`` and what the solve needs), F_theta alone,
and the ``M^-1 rhs`` alone (lnn_fd: the vectorised Cholesky; lnn_diag: ``eigh``; lnn_eig: the two
reflection sweeps and the division by Lambda). Prints one JSON line per (model, part) and a summary.

    PYTHONPATH=. OMP_NUM_THREADS=1 python docs/results/s21d/components.py > docs/results/s21d/components.jsonl
"""

from __future__ import annotations

import json
import os
import time

import torch

from learners.registry import default_config, make_model

B, ROUNDS, REPS = 4096, 5, 8


def median_ms(fn, reps: int = REPS) -> float:
    ts = []
    for _ in range(reps):
        t0 = time.process_time()
        fn()
        ts.append(time.process_time() - t0)
    ts.sort()
    return 1e3 * ts[len(ts) // 2]


def main() -> None:
    torch.set_num_threads(1)
    torch.manual_seed(0)
    q = torch.randn(B, 18) * 0.3
    qd = torch.randn(B, 18)
    u = torch.randn(B, 12)
    models = {v: make_model(v, default_config(v)).eval() for v in ("lnn_fd", "lnn_diag", "lnn_eig")}
    parts: dict[str, dict[str, object]] = {}
    with torch.no_grad():
        for v, m in models.items():
            if v == "lnn_eig":
                terms = lambda m=m: m._eig_terms_t(q, qd)  # noqa: E731
                A, tau, lam, bias = m._eig_terms_t(q, qd)
                rhs = bias.clone()
                solve = lambda m=m, A=A, tau=tau, lam=lam, rhs=rhs: m._inverse_t(A, tau, lam, rhs.clone())  # noqa: E731
            else:
                terms = lambda m=m: m._bias_force_t(q, qd)  # noqa: E731
                P, bias = m._bias_force_t(q, qd)
                P, rhs = P.clone(), bias.clone()
                if v == "lnn_fd":
                    solve = lambda m=m, P=P, rhs=rhs: m._cholesky_solve_t(P, rhs.clone())  # noqa: E731
                else:
                    solve = lambda m=m, P=P, rhs=rhs: m._eig_solve_t(P, rhs.clone())  # noqa: E731
            parts[v] = {
                "step": lambda m=m: m.step(q, qd, u),
                "terms": terms,
                "force": lambda m=m: m._external_force_t(q, qd, u),
                "solve": solve,
                "copy_rhs": lambda rhs=rhs: rhs.clone(),  # subtracted from "solve"
            }
            for fn in parts[v].values():
                for _ in range(2):
                    fn()
        times: dict[tuple[str, str], list[float]] = {}
        for _ in range(ROUNDS):
            for v, ps in parts.items():
                for name, fn in ps.items():
                    times.setdefault((v, name), []).append(median_ms(fn))
    best = {k: min(ts) for k, ts in times.items()}
    for (v, name), ts in sorted(times.items()):
        print(json.dumps({"variant": v, "part": name, "batch": B, "ms_best": round(min(ts), 3),
                          "ms_median": round(sorted(ts)[len(ts) // 2], 3)}))
    summary: dict[str, object] = {"batch": B, "threads": 1, "clock": "cpu", "rounds": ROUNDS,
                                  "loadavg": os.getloadavg()}
    for v in parts:
        solve = best[(v, "solve")] - best[(v, "copy_rhs")]
        summary[f"{v}_solve_ms"] = round(solve, 3)
        summary[f"{v}_solve_share_of_step"] = round(solve / best[(v, "step")], 3)
        summary[f"{v}_terms_share_of_step"] = round(best[(v, "terms")] / best[(v, "step")], 3)
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
