"""``loco view``: turn MCAP recordings into a Rerun recording, and open it.

For a run directory or an ``.mcap`` segment it writes (``--save out.rrd``, headless) or streams to
a spawned viewer a recording with one entity tree per collector and episode::

    collectors/<collector>/episode_<id>                Transform3D (static): grid offset in the 3D view
    collectors/<collector>/episode_<id>/robot/<body>   per-body transforms from the logged qpos
    collectors/<collector>/episode_<id>/trail          the base path
    plots/<collector>/episode_<id>/velocity/{cmd,actual}_{vx,vy,wz}
    plots/<collector>/episode_<id>/reward[/terms/<name>]
    plots/<collector>/episode_<id>/joints/<joint>      joint angles
    plots/<collector>/episode_<id>/contact/<foot>      foot contact flags (0/1)

Timelines: ``step`` (control step within the episode) and ``sim_time``. The robot is drawn with
its collision primitives (small enough for many episodes). An ``.rrd`` argument is opened in the
viewer directly. Rerun shows JSON-in-MCAP only as raw blobs, hence this converter.
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from tqdm import tqdm
from tyro.conf import Positional

from pipeline.archive.errors import ArchiveError
from pipeline.archive.reader import open_run
from pipeline.cliutil import atomic_path, entry_point, parse
from pipeline.errors import UserError
from pipeline.rerun_robot import log_floor, log_robot_static, send_robot_poses
from pipeline.sim import go1_constants as go1
from pipeline.sim.env import quat_rotate_inverse
from pipeline.sim.scene import build_model

FIELDS = ("env_id", "episode_id", "step", "sim_time", "qpos", "command", "reward", "reward_terms",
          "next_qvel", "next_qpos", "foot_contact", "collector_id")


@dataclass(frozen=True)
class ViewConfig:
    """Convert MCAP recordings to Rerun and open them in the viewer."""

    path: Positional[Path]
    """A run directory, an .mcap segment, or an .rrd file."""
    save: Path | None = None
    """Write the recording to this .rrd instead of spawning the viewer (headless)."""
    max_episodes: int = 8
    """At most this many episodes (the longest ones, spread over collectors); 0 = all."""
    collectors: tuple[str, ...] = ()
    """Only these collectors (default all)."""
    reward_terms: bool = True
    """Also plot each reward term."""
    spacing: float = 2.0
    """Grid spacing (m) between episodes in the 3D view."""


def blueprint() -> rrb.Blueprint:
    """3D view of every robot beside velocity, reward and joint plots."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/", contents=["+ world/**", "+ collectors/**"], name="robots"),
            rrb.Vertical(
                rrb.TimeSeriesView(contents="+ plots/**/velocity/**", name="commanded vs actual velocity"),
                rrb.TimeSeriesView(contents="+ plots/**/reward", name="reward"),
                rrb.TimeSeriesView(contents="+ plots/**/joints/**", name="joint angles"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def _episodes(cols: dict[str, np.ndarray], cfg: ViewConfig) -> list[tuple[str, int, np.ndarray]]:
    """(collector, episode id, row indices sorted by step), longest first, at most max_episodes."""
    keys: dict[tuple[str, int], list[int]] = {}
    for i, (cid, eid) in enumerate(zip(cols["collector_id"], cols["episode_id"])):
        keys.setdefault((str(cid), int(eid)), []).append(i)
    items = []
    for (cid, eid), rows in keys.items():
        idx = np.asarray(rows)
        items.append((cid, eid, idx[np.argsort(cols["step"][idx], kind="stable")]))
    items.sort(key=lambda item: (-len(item[2]), item[0], item[1]))
    return items if cfg.max_episodes <= 0 else items[: cfg.max_episodes]


def _scalars(rec: rr.RecordingStream, path: str, times: list, values: np.ndarray) -> None:
    rec.send_columns(path, indexes=times, columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)))


def convert(cfg: ViewConfig, rec: rr.RecordingStream, progress: bool = True) -> dict[str, int]:
    """Log the selected episodes of ``cfg.path`` into ``rec``; returns counts."""
    try:
        run = open_run(cfg.path, strict=False)
        cols = run.read_columns(FIELDS, collectors=cfg.collectors or None)
    except ArchiveError as err:
        raise UserError(str(err)) from err
    damaged = [r for r in run.reports.values() if r.error]
    if len(cols["step"]) == 0:
        why = f" ({damaged[0].segment.name}: {damaged[0].error})" if damaged else ""
        raise UserError(f"{cfg.path}: no transitions to view{why}")
    for report in damaged:
        print(f"loco view: warning: {report.segment.name}: {report.error}", file=sys.stderr)
    model = build_model()
    log_floor(rec, "world/floor", half_size=max(10.0, cfg.spacing * 10))
    episodes = _episodes(cols, cfg)
    side = int(np.ceil(np.sqrt(len(episodes))))
    terms = run_terms(run)
    for k, (cid, eid, rows) in enumerate(tqdm(episodes, desc="episodes", disable=not progress)):
        root = f"collectors/{cid}/episode_{eid}"
        plots = f"plots/{cid}/episode_{eid}"
        offset = [cfg.spacing * (k % side), cfg.spacing * (k // side), 0.0]
        rec.log(root, rr.Transform3D(translation=offset), static=True)
        log_robot_static(rec, model, root=f"{root}/robot", geometry="primitives")
        steps = cols["step"][rows].astype(np.int64)
        times = [rr.TimeColumn("step", sequence=steps), rr.TimeColumn("sim_time", duration=cols["sim_time"][rows])]
        qpos = cols["qpos"][rows].astype(np.float64)
        send_robot_poses(rec, model, qpos, times, root=f"{root}/robot")
        rec.log(f"{root}/trail", rr.LineStrips3D([qpos[:, :3].astype(np.float32)], colors=[(30, 120, 220, 255)],
                                                 radii=[0.004]), static=True)
        nq = cols["next_qpos"][rows].astype(np.float64)
        nv = cols["next_qvel"][rows].astype(np.float64)
        lin = quat_rotate_inverse(nq[:, 3:7], nv[:, :3])
        actual = {"vx": lin[:, 0], "vy": lin[:, 1], "wz": nv[:, 5]}
        for j, name in enumerate(("vx", "vy", "wz")):
            _scalars(rec, f"{plots}/velocity/cmd_{name}", times, cols["command"][rows, j])
            _scalars(rec, f"{plots}/velocity/actual_{name}", times, actual[name])
        _scalars(rec, f"{plots}/reward", times, cols["reward"][rows])
        if cfg.reward_terms:
            for j, name in enumerate(terms[: cols["reward_terms"].shape[1]]):
                _scalars(rec, f"{plots}/reward_terms/{name}", times, cols["reward_terms"][rows, j])
        for j, name in enumerate(go1.JOINT_NAMES):
            _scalars(rec, f"{plots}/joints/{name}", times, qpos[:, 7 + j])
        for j, leg in enumerate(go1.LEGS):
            _scalars(rec, f"{plots}/contact/{leg}", times, cols["foot_contact"][rows, j].astype(np.float64))
    return {"episodes": len(episodes), "transitions": int(sum(len(r) for *_, r in episodes))}


def run_terms(run: object) -> list[str]:
    """Reward term names from the first batch header of the run (empty if none)."""
    for header, _ in run.iter_batches():  # type: ignore[attr-defined]
        return list(header.reward_terms)
    return []


@entry_point("loco view")
def main(argv: list[str]) -> int:
    """Convert and save or view."""
    cfg = parse(ViewConfig, argv, "loco view")
    if not cfg.path.exists():
        raise UserError(f"no such file or directory: {cfg.path}")
    if cfg.path.suffix == ".rrd":
        if cfg.save is not None:
            raise UserError(f"{cfg.path} is already a Rerun recording; open it with `rerun {cfg.path}`")
        return subprocess.call([sys.executable, "-m", "rerun", str(cfg.path)])
    if cfg.max_episodes < 0:
        raise UserError(f"--max-episodes must be >= 0 (0: all), got {cfg.max_episodes}")
    rec = rr.RecordingStream("loco_view")
    if cfg.save is None:
        rec.spawn(default_blueprint=blueprint())
        counts = convert(cfg, rec)
        rec.flush()
        rec.disconnect()
    else:  # written under a temporary name, renamed into place once complete
        if cfg.save.is_dir():
            raise UserError(f"--save {cfg.save} is a directory; give an .rrd file name")
        cfg.save.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(cfg.save) as tmp:
            tmp.write_bytes(b"")  # an unwritable place fails here, before any work
            rec.save(tmp, default_blueprint=blueprint())
            counts = convert(cfg, rec)
            rec.flush()
            rec.disconnect()
    where = f"wrote {cfg.save} (open it with `rerun {cfg.save}`)" if cfg.save else "sent to the viewer"
    print(f"loco view: {counts['episodes']} episodes, {counts['transitions']} transitions; {where}")
    return 0
