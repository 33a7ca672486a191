"""``loco learn`` end to end on a tiny generated archive; bad input; --follow; torchrun DDP."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch

from learners.dataset import load_columns, save_columns
from learners.learn import LearnConfig, main, run
from learners.registry import LEARN_VARIANTS
from learners.store import load_checkpoint, versions
from tests.go1_data import columns_from_env, write_mcap

torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def archive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("run")
    save_columns(d / "run-0000.npz", columns_from_env(num_envs=4, steps=80, episode_s=0.8, seed=1))
    return d


def _args(archive: Path, ck: Path, *extra: str) -> list[str]:
    return [str(archive), "--checkpoints", str(ck), "--steps", "20", "--eval-every", "10",
            "--hidden", "32", "--batch-size", "64", "--no-progress", *extra]


def test_learn_writes_checkpoint_manifest_and_csv(archive: Path, tmp_path: Path, capsys) -> None:
    ck = tmp_path / "ck"
    assert main(_args(archive, ck, "--variant", "lnn_fd", "--seed", "3")) == 0
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert line["variant"] == "lnn_fd" and line["iteration"] == 20
    c = load_checkpoint(ck / "lnn_fd")
    m = c.manifest
    assert m.version == 0 and m.samples == 20 * 64 and m.config["seed"] == 3
    assert m.data_hash == load_columns(archive)[1]
    assert {"val_loss", "val_loss_norm", "val_state_err", "train_loss"} <= set(m.metrics)
    with open(c.path / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["iteration"]) for r in rows] == [0, 10, 20]
    assert {"iteration", "train_loss", "val_loss", "val_loss_norm"} <= set(rows[0])
    # the CSV's last row is what the manifest reports, and the curve moved (three distinct evaluations)
    assert float(rows[-1]["val_loss"]) == pytest.approx(m.metrics["val_loss"], rel=1e-5)  # the CSV keeps 6 digits
    assert float(rows[-1]["val_loss_norm"]) == pytest.approx(m.metrics["val_loss_norm"], rel=1e-5)
    assert len({r["val_loss"] for r in rows}) == 3 and float(rows[-1]["val_loss_norm"]) != 1.0
    model = c.build()
    q = torch.zeros(2, 18)
    assert model.step(q, q, torch.zeros(2, 12))[0].shape == (2, 18)


def test_learn_from_an_mcap_run(tmp_path: Path, capsys) -> None:
    run_dir = write_mcap(tmp_path / "run-7", columns_from_env(num_envs=4, steps=60, episode_s=0.6, seed=2), "run-7")
    assert main(_args(run_dir, tmp_path / "ck", "--variant", "actuator")) == 0
    m = load_checkpoint(tmp_path / "ck" / "actuator").manifest
    assert m.data_hash == load_columns(run_dir)[1] and m.config["archive"] == str(run_dir)
    assert m.metrics["val_loss_norm"] < 1.0


def test_rollout_loss_training(archive: Path, tmp_path: Path, capsys) -> None:
    assert main(_args(archive, tmp_path, "--variant", "bnn", "--rollout-horizon", "4")) == 0
    m = load_checkpoint(tmp_path / "bnn").manifest
    assert m.config["rollout_horizon"] == 4 and m.samples == 20 * 64  # 16 windows of 4 per step
    assert main(_args(archive, tmp_path, "--variant", "lnn_com", "--rollout-horizon", "4")) == 2
    assert "full-state forward model" in capsys.readouterr().err
    # fine-tune from the checkpoint just written; a checkpoint of another variant is refused
    assert main(_args(archive, tmp_path, "--variant", "bnn", "--init-from", str(tmp_path / "bnn"))) == 0
    m1 = load_checkpoint(tmp_path / "bnn").manifest
    assert m1.version == 1 and m1.config["init_from"] == str(tmp_path / "bnn")
    assert main(_args(archive, tmp_path, "--variant", "lnn_fd", "--init-from", str(tmp_path / "bnn"))) == 2
    assert "is a bnn checkpoint" in capsys.readouterr().err


def test_learn_all_variants(archive: Path, tmp_path: Path) -> None:
    paths = run(LearnConfig(archive=archive, all=True, checkpoints=tmp_path, steps=2, dreamer_steps=3, eval_every=1,
                            hidden=16, batch_size=32, progress=False))
    assert sorted(p.parent.name for p in paths) == sorted(LEARN_VARIANTS)
    for p in paths:
        ck = load_checkpoint(p)
        ck.build()
        steps = 3 if p.parent.name == "dreamer" else 2  # --dreamer-steps applies to the dreamer heads only
        assert ck.manifest.samples == steps * 32 and ck.manifest.config["train"]["steps"] == steps


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--variant", "bnn", "--all"], "exactly one of"),
        ([], "exactly one of"),
    ],
)
def test_bad_input_is_one_line_exit_2(archive: Path, tmp_path: Path, capsys, argv: list[str], message: str) -> None:
    assert main(_args(archive, tmp_path, *argv)) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("loco learn: error:") and message in err and "\n" not in err


def test_variant_is_a_choice_list_as_in_plan(archive: Path, tmp_path: Path, capsys) -> None:
    assert main(_args(archive, tmp_path, "--variant", "nope")) == 2  # one line, not tyro's box
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "invalid choice 'nope'" in err[0] and "--variant" in err[0]


def test_old_archive_flag_still_works_with_a_warning(tmp_path: Path, capsys) -> None:
    assert main(["--archive", str(tmp_path / "missing"), "--variant", "bnn"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0] == (f"loco learn: warning: --archive is deprecated; pass the run folder first: "
                      f"`loco learn {tmp_path / 'missing'} ...`")
    assert err[1] == f"loco learn: error: no run folder or archive at {tmp_path / 'missing'}"


def test_cuda_on_a_cpu_torch_is_one_line(archive: Path, tmp_path: Path, capsys) -> None:
    import torch

    if torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    assert main(_args(archive, tmp_path, "--variant", "bnn", "--device", "cuda")) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("loco learn: error: --device cuda: torch ") and "use --device cpu" in err
    assert "\n" not in err


def test_missing_archive_is_one_line_exit_2(tmp_path: Path, capsys) -> None:
    assert main(_args(tmp_path / "missing", tmp_path, "--variant", "bnn")) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"loco learn: error: no run folder or archive at {tmp_path / 'missing'}"


def test_follow_picks_up_new_segments_and_publishes(archive: Path, tmp_path: Path) -> None:
    run_dir = tmp_path / "live"
    run_dir.mkdir()
    shutil.copy(archive / "run-0000.npz", run_dir / "run-0000.npz")
    cfg = LearnConfig(archive=run_dir, variant="bnn", checkpoints=tmp_path / "ck", follow=True, eval_every=5,
                      hidden=16, batch_size=32, publish_every_s=0.5, poll_s=0.2, follow_max_s=6.0, progress=False)
    out: list[Path] = []
    th = threading.Thread(target=lambda: out.extend(run(cfg)))
    th.start()
    deadline = time.monotonic() + 5.0
    while not versions(tmp_path / "ck", "bnn") and time.monotonic() < deadline:  # first version published
        time.sleep(0.05)
    save_columns(run_dir / "run-0001.npz", columns_from_env(num_envs=4, steps=40, episode_s=0.8, seed=2,
                                                             collector_id="sim1"))
    th.join(timeout=30)
    assert not th.is_alive()
    assert len(out) >= 2 and len(versions(tmp_path / "ck", "bnn")) == len(out)
    first, last = load_checkpoint(out[0]).manifest, load_checkpoint(out[-1]).manifest
    assert last.config["n_train"] > first.config["n_train"]
    assert last.data_hash != first.data_hash


@pytest.mark.slow
def test_torchrun_ddp_two_ranks(archive: Path, tmp_path: Path) -> None:
    torchrun = Path(sys.executable).parent / "torchrun"
    loco = Path(sys.executable).parent / "loco"
    env = dict(os.environ, OMP_NUM_THREADS="1", MASTER_ADDR="127.0.0.1")
    from pipeline.bus import free_port

    cmd = [str(torchrun), "--nproc-per-node", "2", "--master-addr", "127.0.0.1", "--master-port", str(free_port()),
           str(loco), "learn", *_args(archive, tmp_path / "ck", "--variant", "bnn")]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env, cwd=ROOT)
    assert res.returncode == 0, res.stderr[-2000:]
    assert versions(tmp_path / "ck", "bnn") == [0], "only rank 0 writes"
    m = load_checkpoint(tmp_path / "ck" / "bnn").manifest
    assert m.config["world_size"] == 2 and m.samples == 20 * 64 * 2


def test_extra_archives_join_the_data_set_without_moving_the_first_ones_split(archive: Path, tmp_path: Path) -> None:
    from learners.learn import load_dataset

    archive = tmp_path / "first"  # enough episodes that the hash alone fills every split (no tiny-set rule)
    save_columns(archive / "run-0000.npz", columns_from_env(num_envs=8, steps=100, episode_s=0.2, seed=1))
    extra = tmp_path / "planA"
    save_columns(extra / "run-0000.npz", columns_from_env(num_envs=2, steps=60, episode_s=0.6, seed=5))
    alone = load_dataset(LearnConfig(archive=archive))
    both = load_dataset(LearnConfig(archive=archive, extra_archives=(extra,)))
    n_extra = len(load_columns(extra)[0]["step"])
    assert len(both) == len(alone) + n_extra
    (name,) = alone.collectors
    assert sorted(both.collectors) == sorted([name, f"planA.{name}"])  # the extra archive's is its own collector
    assert set(alone.episode_keys) < set(both.episode_keys)
    first = both.collectors.index(name)
    for split in ("train", "val", "test"):  # the first archive's episodes keep their split
        def keys(ds: object, rows: torch.Tensor) -> set[str]:
            return {str(k) for k in ds.episode_keys[ds.td["episode"][rows].unique().numpy()]}  # type: ignore[attr-defined]

        rows = both.index[split][both.td["collector"][both.index[split]] == first]
        assert keys(both, rows) == keys(alone, alone.index[split])
    assert both.data_hash != alone.data_hash


def test_no_clone_extra_keeps_the_planners_actions_out_of_the_cloned_policy(archive: Path, tmp_path: Path) -> None:
    from learners.learn import clone_collectors, load_dataset
    from learners.train import make_task

    extra = tmp_path / "planA"
    cols = columns_from_env(num_envs=2, steps=60, episode_s=0.6, seed=5)
    save_columns(extra / "run-0000.npz", cols)
    cfg = LearnConfig(archive=archive, extra_archives=(extra,), clone_extra=False)
    ds = load_dataset(cfg)
    (name,) = clone_collectors(cfg, ds) or ()
    assert not name.startswith("planA.")
    task = make_task("dreamer", ds, hidden=16, clone_collectors=clone_collectors(cfg, ds))
    first = ds.td["collector"] == ds.collectors.index(name)
    weight = task.clone_weight
    assert weight is not None and weight.sum() == first.sum() and 0 < first.sum() < len(ds)
    def policy_loss(td: object) -> float:
        with torch.no_grad():
            return float(task._parts(task.model, td)["policy"])  # type: ignore[arg-type]

    before = policy_loss(ds.td)
    noisy = ds.td.clone()
    noisy["policy_action"][~first] += 5.0  # the planner's rows: ignored by π_θ
    assert policy_loss(noisy) == pytest.approx(before, rel=1e-6)
    noisy["policy_action"][first] += 5.0
    assert policy_loss(noisy) > before + 1.0
    ck = tmp_path / "ck"  # and through the CLI, recorded in the manifest
    assert main(_args(archive, ck, "--variant", "dreamer", "--extra-archives", str(extra), "--no-clone-extra")) == 0
    m = load_checkpoint(ck / "dreamer").manifest
    assert m.config["extra_archives"] == [str(extra)] and m.config["clone_extra"] is False
    assert m.config["n_train"] + m.config["n_val"] + m.config["n_test"] == len(ds)


@pytest.mark.parametrize(("extra", "message"),
                         [("missing", "no run folder or archive"), ("same", "is the first archive")])
def test_bad_extra_archive_is_one_line(archive: Path, tmp_path: Path, capsys, extra: str, message: str) -> None:
    path = archive if extra == "same" else tmp_path / "nowhere"
    assert main(_args(archive, tmp_path / "ck", "--variant", "bnn", "--extra-archives", str(path))) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
