"""The collector: batching, policies, and a real ``loco collect`` process publishing over Zenoh."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from collectors.batcher import Batcher
from collectors.policies import load_policy
from pipeline.bus import BusConfig, free_port, open_session, tcp_endpoint
from pipeline.errors import UserError
from schemas import FIELDS, decode, decode_event, to_numpy

REPO = Path(__file__).resolve().parents[2]


def _step(n: int, t: int, obs_dim: int = 42, k: int = 3) -> SimpleNamespace:
    """A fake StepOutput for N envs at step t (every value encodes t and the env)."""
    env = np.arange(n)
    fields = {}
    for f in FIELDS:
        width = f.resolve_width(obs_dim, k)
        shape = (n,) if width is None else (n, width)
        if f.dtype == "bool":
            fields[f.name] = np.zeros(shape, bool)
        else:
            base = (t * 100 + env).reshape((n,) + (1,) * (len(shape) - 1))
            fields[f.name] = np.broadcast_to(base, shape).astype(f.dtype)
    fields["env_id"] = env.astype(np.int32)
    return SimpleNamespace(**fields)


def test_batcher_rows_are_step_major_and_partial_batches_are_cut() -> None:
    b = Batcher(num_envs=3, steps_per_batch=4, obs_dim=42, n_terms=3)
    for t in range(4):
        out = _step(3, t)
        b.add(out, np.full((3, 12), t, np.float64))
    assert b.full and b.rows == 12
    cols = b.take()
    assert cols["env_id"].tolist() == [0, 1, 2] * 4
    assert cols["step"].tolist() == [100 * t + e for t in range(4) for e in range(3)]
    assert cols["obs"].shape == (12, 42) and cols["obs"].dtype == np.float32
    assert cols["policy_action"][:, 0].tolist() == [t for t in range(4) for _ in range(3)]
    b.add(_step(3, 9), np.zeros((3, 12)))
    part = b.take()
    assert len(part["env_id"]) == 3 and part["step"].tolist() == [900, 901, 902] and b.rows == 0


def test_policies_and_noise() -> None:
    obs = np.zeros((4, 42))
    obs[:, 39] = 0.5  # forward command
    for kind in ("scripted", "random"):
        policy = load_policy(kind, None, 4, noise_std=0.0, seed=1)
        action, clean = policy.act(obs)
        assert action.shape == (4, 12) and np.array_equal(action, clean) and policy.policy_id == kind
    noisy = load_policy("scripted", None, 4, noise_std=0.3, seed=1)
    action, clean = noisy.act(obs)
    reference, _ = load_policy("scripted", None, 4).act(obs)
    assert np.allclose(clean, reference) and not np.allclose(action, clean)
    assert 0.15 < np.std(action - clean) < 0.45 and noisy.policy_id == "scripted+noise0.3"
    with pytest.raises(UserError, match="--noise"):
        load_policy("random", None, 4, noise_std=-1.0)


def test_expert_without_checkpoint_is_a_one_line_error(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="no expert checkpoint at"):
        load_policy("expert", tmp_path / "nothing", 2)
    out = subprocess.run([sys.executable, "-m", "pipeline.cli", "collect", "--policy", "expert", "--checkpoint",
                          str(tmp_path / "nothing")], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1
    assert "no expert checkpoint at" in out.stderr


class _Listener:
    """The test's own Zenoh session: listens where the collector connects, records what arrives."""

    def __init__(self, run: str) -> None:
        from zenoh import SampleKind, ext

        self.endpoint = tcp_endpoint(free_port())
        self.session = open_session(BusConfig(listen=(self.endpoint,), connect=()))
        self.batches: list[tuple[str, object, object]] = []
        self.events: list[object] = []
        self.alive: list[tuple[str, bool]] = []
        self.lock = threading.Lock()

        def on_tx(sample: object) -> None:
            header, batch = decode(sample.payload.to_bytes())  # type: ignore[attr-defined]
            with self.lock:
                self.batches.append((str(sample.key_expr), header, batch))  # type: ignore[attr-defined]

        def on_ev(sample: object) -> None:
            with self.lock:
                self.events.append(decode_event(sample.payload.to_bytes()))  # type: ignore[attr-defined]

        def on_alive(sample: object) -> None:
            with self.lock:
                self.alive.append((str(sample.key_expr), sample.kind == SampleKind.PUT))  # type: ignore[attr-defined]

        history = ext.HistoryConfig(detect_late_publishers=True, max_samples=1024)
        recovery = ext.RecoveryConfig(heartbeat=True, periodic_queries=None)
        self.subs = [
            ext.declare_advanced_subscriber(self.session, f"loco/{run}/tx/*", on_tx, history=history,
                                            recovery=recovery),
            ext.declare_advanced_subscriber(self.session, f"loco/{run}/ev/*", on_ev, history=history,
                                            recovery=recovery),
            self.session.liveliness().declare_subscriber(f"loco/{run}/alive/*", on_alive, history=True),
        ]

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        self.session.close()


def _collect(*args: str) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen([sys.executable, "-m", "pipeline.cli", "collect", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=REPO, start_new_session=True)


def _wait_until(predicate: object, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not predicate():  # type: ignore[operator]
        time.sleep(0.05)


@pytest.mark.timeout(90)
def test_collector_publishes_ordered_batches_events_and_liveliness(tmp_path: Path) -> None:
    listener = _Listener("col")
    try:
        proc = _collect("--run-id", "col", "--collector-id", "c3", "--envs", "3", "--batch", "8",
                        "--transitions", "100", "--noise", "0.2", "--policy", "random", "--linger-s", "0.5",
                        "--spool-dir", str(tmp_path / "spool"), "--connect", listener.endpoint, "--listen")
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 3, err  # no recorder confirmed: everything went to the spool
        summary = json.loads(out.strip().splitlines()[-1])
        _wait_until(lambda: any(not up for _, up in listener.alive), 10)
    finally:
        listener.close()
    # 100 transitions, 3 envs: 34 steps -> 102 rows, batches of 8 steps (24 rows) + a last one of 2 steps
    assert summary["transitions"] == 102 and summary["batches"] == 5 and summary["last_seq"] == 4
    assert summary["spooled"] == 5 and not summary["acked"] and "spooled to" in err
    from pipeline.archive.reader import open_run

    spool = open_run(Path(summary["spool"][0]))
    assert [h.seq for h, _ in spool.iter_batches()] == [0, 1, 2, 3, 4]
    assert [e.kind for e in spool.iter_events()] == ["start", "stop"]
    keys = {key for key, _, _ in listener.batches}
    assert keys == {"loco/col/tx/c3"}
    seqs = [header.seq for _, header, _ in listener.batches]
    assert seqs == list(range(5)), "seq must start at 0 and increase strictly, in order"
    rows = [batch.num_rows for _, _, batch in listener.batches]
    assert rows == [24, 24, 24, 24, 6]
    header = listener.batches[0][1]
    assert header.collector_id == "c3" and header.run_id == "col" and header.policy_id == "random+noise0.2"
    cols = to_numpy(listener.batches[0][2])
    assert cols["env_id"].tolist()[:6] == [0, 1, 2, 0, 1, 2] and cols["step"].tolist()[:6] == [0, 0, 0, 1, 1, 1]
    noise = cols["action"] - cols["policy_action"]
    assert 0.1 < float(noise.std()) < 0.3
    assert np.array_equal(cols["obs"][3:6], cols["next_obs"][0:3])  # successor rows pair up

    kinds = [e.kind for e in listener.events]
    assert kinds[0] == "start" and kinds[-1] == "stop"
    stop = listener.events[-1].data
    assert stop == {"last_seq": 4, "transitions": 102, "reason": "done"}
    assert listener.events[0].data["envs"] == 3 and listener.events[0].data["obs_dim"] == 42
    assert listener.alive[0] == ("loco/col/alive/c3", True) and listener.alive[-1] == ("loco/col/alive/c3", False)


@pytest.mark.timeout(90)
def test_sigterm_flushes_and_reports_and_replay_answers(tmp_path: Path) -> None:
    from zenoh import ConsolidationMode

    listener = _Listener("sig")
    try:
        proc = _collect("--run-id", "sig", "--collector-id", "c0", "--envs", "2", "--batch", "5",
                        "--seconds", "60", "--linger-s", "0.5", "--spool-dir", str(tmp_path / "spool"),
                        "--connect", listener.endpoint, "--listen")
        _wait_until(lambda: len(listener.batches) >= 3, 40)
        replies = listener.session.get("loco/sig/replay/c0?first=1;last=2", consolidation=ConsolidationMode.NONE,
                                       timeout=10)
        replayed = [decode(r.ok.payload.to_bytes())[0].seq for r in replies if r.ok is not None]
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
        _wait_until(lambda: any(e.kind == "stop" for e in listener.events), 10)
    finally:
        listener.close()
    assert proc.returncode == 3, err  # stopped, no recorder to confirm: spooled
    assert replayed == [1, 2], "the replay queryable re-sends exactly the asked seq range"
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["reason"] == "signal"
    stops = [e for e in listener.events if e.kind == "stop"]
    assert stops and stops[0].data["reason"] == "signal" and stops[0].data["last_seq"] == summary["last_seq"]
    assert [h.seq for _, h, _ in listener.batches] == list(range(summary["batches"]))
    assert sum(b.num_rows for _, _, b in listener.batches) == summary["transitions"]


def test_bad_arguments_are_one_line_errors() -> None:
    for args, text in ((["--envs", "0"], "--envs"), (["--collector-id", "a/b"], "--collector-id"),
                       (["--connect", "localhost"], "not a Zenoh endpoint")):
        out = subprocess.run([sys.executable, "-m", "pipeline.cli", "collect", *args], capture_output=True,
                             text=True, timeout=60, cwd=REPO)
        assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1 and text in out.stderr, out.stderr


def test_push_and_command_scale_reach_the_env_config() -> None:
    from collectors.main import CollectConfig, collector_env_config
    from pipeline.sim.config import RandomizationConfig, with_pushes

    env_cfg = collector_env_config(CollectConfig(envs=2, push="kick", push_interval_s=2.0, command_scale=1.5))
    assert env_cfg.randomization.push_kind == "kick" and env_cfg.randomization.push_interval_s == 2.0
    assert env_cfg.commands.vx == (-0.75, 1.5) and env_cfg.commands.wz == (-1.5, 1.5)
    assert collector_env_config(CollectConfig()).randomization.push_interval_s is None
    assert with_pushes(RandomizationConfig(), "force", 1.0).push_kind == "force"
