"""`make mutate`: mutation testing of the modules whose bugs would corrupt data or results.

Each module is mutated by mutmut (pinned in the ``mutate`` extra) against its targeted tests only, in a
scratch copy of the working tree (``MUTATE_DIR``, default ``runs/mutate/<module>``), so a run that is
killed part-way never leaves a mutated file in the checkout. Modules run one after another, smallest
first, with one mutmut worker each, under ``nice`` and a per-module wall-clock cap (``MUTATE_CAP_S``);
a module that hits its cap reports the mutants it finished as a partial score. One JSON line per module
goes to stdout and to ``<MUTATE_DIR>/scores.jsonl``:

    {"module": ..., "functions": ..., "mutants": N, "killed": k, "survived": s, "timeout": t,
     "not_checked": n, "score": k / (k + s + t... ), "complete": bool, "survivors": [names]}

Usage: ``python tools/mutate.py [MODULE ...]`` (names from :data:`MODULES`; all when none given).
``MUTATE_SURVIVORS_OF=<an earlier scores.jsonl>`` re-runs only the mutants that survived there (after new
tests: that run's score is over those survivors). ``MUTATE_TREE`` mutates another tree (default: this one).
``MUTATE_RESUME=1`` continues a module whose earlier run hit its cap, in the same scratch copy (same
tree, same tests): mutmut checks only the mutants not checked yet, and the score line covers them all.
Not part of ``make test``: a full run takes tens of minutes on two cores.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TREE = Path(os.environ.get("MUTATE_TREE", REPO)).resolve()
"""The tree to mutate (default this checkout; ``MUTATE_TREE`` names another, e.g. an older commit's)."""
ROOMS = ("schemas", "pipeline", "collectors", "learners", "planners", "apps")


@dataclass(frozen=True)
class Target:
    """One module under mutation."""

    source: str
    """The file mutmut mutates (relative to the repo)."""
    tests: tuple[str, ...]
    """The targeted tests that must kill its mutants."""
    functions: tuple[str, ...] = ()
    """Only mutants of these functions count (``Class.method`` or ``function``); empty: the whole file."""
    select: str = ""
    """A pytest ``-k`` expression narrowing ``tests`` (empty: all of them)."""


LNN = "LagrangianDynamics."
MODULES: dict[str, Target] = {
    "accounting": Target(
        "pipeline/record/accounting.py",
        ("tests/reliability/test_stop_handshake.py", "tests/pipeline/test_accounting.py"),
    ),
    "mppi": Target(
        "planners/mppi.py",
        ("tests/planners/test_mppi.py", "tests/planners/test_mppi_weighting.py", "tests/planners/test_objective.py"),
        # the weighting: ranking, softmax scores, returns, the weighted moments. `MPPI.plan` itself is
        # decorated (@torch.inference_mode) and mutmut 3 mutates no decorated function, so its weighting
        # lives in `weighted_moments`.
        ("objective_scores", "elite_scores", "discounted_returns", "weighted_moments"),
    ),
    "transition": Target(
        "schemas/transition.py",
        (
            "tests/schemas/test_transition.py",
            "tests/schemas/test_transition_edges.py",
            "tests/pipeline/test_archive_reader_validation.py",  # decode_layout's tests
        ),
    ),
    "reader": Target(
        "pipeline/archive/reader.py",
        (
            "tests/pipeline/test_archive_reader.py",
            "tests/pipeline/test_archive_reader_validation.py",
            "tests/pipeline/test_archive_truncation.py",
        ),
    ),
    "lagrangian": Target(
        "learners/models/lagrangian.py",
        ("tests/learners/test_lagrangian.py", "tests/learners/test_physical_lnn.py",
         "tests/learners/test_action_input.py", "tests/learners/test_actuator_law.py"),
        tuple(
            LNN + f
            for f in (
                "_inference_path", "_work", "_activate_into", "_bias_force_t", "_cholesky_solve_t",
                "_tri_solve_t", "_external_force_t", "_forward_dynamics_t", "_eig_solve_t",
                "forward_dynamics", "step",
            )
        ),
        # the tests that run the inference path, and step's PD-actuator sub-steps (the whole files take
        # ~100 s a mutant here)
        "inference or grad_mode or substeps or pd_law",
    ),
}
"""Smallest first: the order `make mutate` runs them in."""


def _mutant_glob(source: str, function: str) -> str:
    """mutmut's name for the mutants of one function: ``pkg.mod.x_f__mutmut_*`` or ``pkg.mod.xǁCǁm__mutmut_*``."""
    module = source.removesuffix(".py").replace("/", ".")
    if "." in function:
        cls, meth = function.split(".")
        return f"{module}.xǁ{cls}ǁ{meth}__mutmut_*"
    return f"{module}.x_{function}__mutmut_*"


def _copy_tree(dest: Path) -> None:
    """Copy the checkout's tracked and untracked-but-not-ignored files to ``dest`` (fresh)."""
    if dest.exists():
        shutil.rmtree(dest)
    if (TREE / ".git").exists():
        files = subprocess.run(
            ["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=TREE, check=True, capture_output=True
        ).stdout.split(b"\0")
    else:  # an exported tree (git archive): every file in it
        files = [str(p.relative_to(TREE)).encode() for p in TREE.rglob("*") if p.is_file()]
    for raw in files:
        if not raw:
            continue
        rel = raw.decode()
        src = TREE / rel
        if not src.is_file():
            continue
        (dest / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dest / rel)


FRESH_CACHES = "mutate_fresh_caches"
_FRESH_CACHES_PLUGIN = '''"""pytest plugin of tools/mutate.py: clear the functools caches of loco's modules per session.

mutmut forks each mutant's test run from a process that already ran the tests once (its stats pass), so
an ``lru_cache`` filled there (``schemas.transition._base_schema``, which calls ``Field.arrow_type``)
would hand the mutant's run results computed by the unmutated code, and its mutants would "survive"
without ever running.
"""

import sys

ROOMS = {rooms!r}


def pytest_sessionstart(session):
    for name, module in list(sys.modules.items()):
        if name.split(".")[0] not in ROOMS or module is None:
            continue
        for value in list(vars(module).values()):
            for obj in (value, *vars(value).values()) if isinstance(value, type) else (value,):
                clear = getattr(obj, "cache_clear", None)
                if callable(clear):
                    clear()
'''


def _setup_cfg(t: Target) -> str:
    """mutmut's config for one module (only the targeted tests that exist in the tree)."""
    lines = "\n    ".join
    return (
        "[mutmut]\n"
        f"source_paths = {t.source}\n"
        f"also_copy =\n    {lines([r + '/' for r in ROOMS] + [FRESH_CACHES + '.py'])}\n"
        f"pytest_add_cli_args_test_selection =\n    {lines(t.tests + (('-k', t.select) if t.select else ()))}\n"
        f"pytest_add_cli_args =\n    -q\n    -p\n    no:cacheprovider\n    -p\n    {FRESH_CACHES}\n"
        "use_git_change_detection = false\n"
    )


_RESULT = re.compile(r"^\s*(\S+__mutmut_\d+): (.+)$")


def run_module(name: str, t: Target, root: Path, cap_s: float) -> dict:
    """Mutate one module in ``root/name`` for at most ``cap_s`` seconds; return its score line."""
    work = root / name
    if not (os.environ.get("MUTATE_RESUME") and (work / "mutants").is_dir()):
        _copy_tree(work)  # with MUTATE_RESUME=1 an earlier capped run's scratch copy goes on where it stopped
    tests = tuple(p for p in t.tests if (work / p).is_file())
    if not tests:
        raise SystemExit(f"mutate: none of {t.tests} exists in {TREE}")
    t = Target(t.source, tests, t.functions, t.select)
    (work / "setup.cfg").write_text(_setup_cfg(t))
    (work / f"{FRESH_CACHES}.py").write_text(_FRESH_CACHES_PLUGIN.replace("{rooms!r}", repr(set(ROOMS))))
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONPATH=str(work), CI="")
    mutmut = [sys.executable, "-m", "mutmut"]
    patterns = [_mutant_glob(t.source, f) for f in t.functions]
    only = _previous_survivors(t.source)
    run_patterns = only if only is not None else patterns
    t0 = time.monotonic()
    cmd = ["nice", "-n", "15", *mutmut, "run", "--max-children", "1", *run_patterns]
    with open(work / "mutmut-run.log", "w") as log:
        proc = _run_capped(cmd, work, env, log, cap_s)
    wall = time.monotonic() - t0
    out = subprocess.run([*mutmut, "results", "--all", "true"], cwd=work, env=env, capture_output=True, text=True)
    status: dict[str, str] = {}
    for line in out.stdout.splitlines():
        m = _RESULT.match(line)
        if m:
            status[m.group(1)] = m.group(2).strip()
    if only is not None:
        status = {k: v for k, v in status.items() if k in only}
    elif t.functions:
        globs = [re.compile(re.escape(p).replace(r"\*", r"\d+") + "$") for p in patterns]
        status = {k: v for k, v in status.items() if any(g.match(k) for g in globs)}
    counts: dict[str, int] = {}
    for v in status.values():
        counts[v] = counts.get(v, 0) + 1
    killed = counts.get("killed", 0)
    survived = counts.get("survived", 0) + counts.get("no tests", 0)  # a mutant no test runs survives
    timeout = counts.get("timeout", 0)
    checked = killed + survived + timeout + counts.get("segfault", 0) + counts.get("suspicious", 0)
    line = {
        "module": t.source,
        "functions": list(t.functions) or "all",
        "tests": list(t.tests),
        "mutants": len(status),
        "killed": killed,
        "survived": survived,
        "timeout": timeout,
        "other": {k: v for k, v in counts.items() if k not in ("killed", "survived", "timeout", "no tests")},
        "score": round((checked - survived) / checked, 3) if checked else None,
        "complete": proc.returncode == 0 and not counts.get("not checked", 0),
        "wall_s": round(wall, 1),
        "survivors": sorted(k for k, v in status.items() if v in ("survived", "no tests")),
    }
    return line


def _previous_survivors(source: str) -> list[str] | None:
    """With ``MUTATE_SURVIVORS_OF=<scores.jsonl>``: the survivors that run listed for ``source`` (the
    "after" pass re-runs only those against the new tests), else None."""
    prev = os.environ.get("MUTATE_SURVIVORS_OF")
    if not prev:
        return None
    lines = [json.loads(x) for x in Path(prev).read_text().splitlines() if x.strip()]
    mine = [x for x in lines if x["module"] == source]
    return mine[-1]["survivors"] if mine else None


def _run_capped(cmd: list[str], cwd: Path, env: dict, log, cap_s: float) -> subprocess.CompletedProcess:
    """Run ``cmd`` in its own process group; at ``cap_s`` stop the group (mutmut saves results as it goes)."""
    p = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        rc = p.wait(timeout=cap_s)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, 15)
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, 9)
            p.wait()
        rc = 124
    return subprocess.CompletedProcess(cmd, rc)


def main(argv: list[str]) -> int:
    names = argv or list(MODULES)
    unknown = [n for n in names if n not in MODULES]
    if unknown:
        print(f"mutate: unknown module {unknown[0]!r} (one of {', '.join(MODULES)})", file=sys.stderr)
        return 2
    root = Path(os.environ.get("MUTATE_DIR", REPO / "runs" / "mutate")).resolve()
    cap_s = float(os.environ.get("MUTATE_CAP_S", "1800"))
    root.mkdir(parents=True, exist_ok=True)
    for n in names:
        line = run_module(n, MODULES[n], root, cap_s)
        text = json.dumps(line)
        print(text, flush=True)
        with open(root / "scores.jsonl", "a") as f:
            f.write(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
