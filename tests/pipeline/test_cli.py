"""The `loco` dispatcher: fast help, lazy imports, one-line errors."""

import json
import subprocess
import sys

from pipeline.cli import COMMANDS, main


def run_loco(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pipeline.cli", *args], capture_output=True, text=True, timeout=120)


def test_help_lists_commands_without_heavy_imports() -> None:
    code = (
        "import sys; from pipeline.cli import main; main(['--help']); "
        "print(sorted(m for m in ('torch', 'mujoco', 'zenoh') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip().endswith("[]"), out.stdout
    for name in COMMANDS:
        assert name in out.stdout


def test_unknown_command_is_one_line_error() -> None:
    assert main(["no-such-command"]) == 2
    out = run_loco("no-such-command")
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1


def test_bad_argument_exits_two() -> None:
    out = run_loco("sim", "--envs", "many")
    assert out.returncode == 2


def test_sim_user_error_is_one_line() -> None:
    out = run_loco("sim", "--envs", "0")
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == ["loco sim: error: --envs must be > 0, got 0"]


def test_sim_runs_and_reports() -> None:
    out = run_loco("sim", "--envs", "2", "--seconds", "1")
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert summary["falls"] == 0 and summary["mean_forward_speed"] > 0.1


def test_bench_sim_prints_json_fields() -> None:
    out = run_loco("bench", "sim", "--envs", "4", "--steps", "5", "--rounds", "1")
    assert out.returncode == 0, out.stderr
    record = json.loads(out.stdout.strip().splitlines()[-1])
    assert record["bench"] == "sim" and record["envs"] == 4
    assert record["transitions_per_s"] > 0 and record["raw_mujoco_transitions_per_s"] > 0 and record["ratio"] > 0


def test_bench_sim_rates_are_transitions_over_the_best_round(monkeypatch) -> None:
    """With fake round times (env 2, 1 s; bare 0.5, 0.25 s) around the real rounds: the rates are
    envs x steps over the best round of each, and the ratio is bare time / env time = 0.25."""
    from pipeline.sim import bench

    env_s, bare_s = iter([2.0, 1.0]), iter([0.5, 0.25])
    real_env, real_bare = bench._env_round, bench._bare_round

    def env_round(cfg):
        _, *rest = real_env(cfg)
        return (next(env_s), *rest)

    monkeypatch.setattr(bench, "_env_round", env_round)
    monkeypatch.setattr(bench, "_bare_round", lambda *a: (real_bare(*a), next(bare_s))[1])
    record = bench.run(bench.SimBenchConfig(envs=2, steps=3, rounds=2))
    assert record["transitions_per_s"] == 6 / 1.0 and record["raw_mujoco_transitions_per_s"] == 6 / 0.25
    assert record["ratio"] == 0.25 and record["substeps"] > 0


def test_version_and_torchrl_logs_off_stdout() -> None:
    from pipeline import __version__

    out = run_loco("--version")
    assert out.returncode == 0 and out.stdout.startswith(f"loco {__version__} (git ")
    code = ("import os; os.environ.pop('TORCHRL_CONSOLE_STREAM', None); from pipeline.cli import main; "
            "main(['no-such-command']); from torchrl import torchrl_logger; torchrl_logger.info('hello from torchrl')")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "hello from torchrl" not in proc.stdout and "hello from torchrl" in proc.stderr
