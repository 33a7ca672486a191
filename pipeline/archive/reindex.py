"""``loco reindex RUN``: rebuild ``manifest.json`` from what is on disk (the manifest is derived data).

Like ``ros2 bag reindex`` for rosbag2's metadata or Kafka rebuilding its indexes from the log: the
segments are the truth, the manifest a summary of them. A manifest cut short by a SIGKILL, deleted or
damaged is rebuilt from

* the run's segments (``<run_id>-NNNN.mcap``, read as far as they read, ``loco recover``'s copies in
  place of the originals): every batch's ``(collector, seq)`` and rows, the start / stop / heartbeat
  events (layout, stopped, ``last_seq``), the quarantined payloads; the first recorded segment's
  ``loco.run`` metadata gives ``created_unix_ns`` and ``config.recorder``;
* the collectors' spools, when there are any (``RUN/logs/spool-*``, where ``loco launch`` puts them,
  or ``--spools``): their stop events say how far each collector published, so ``missing`` counts
  what the collectors sent, and the result says how many missing batches a spool holds (merge them
  with ``loco ingest``). Spools are only read here.

What a rebuilt manifest cannot know (it was never written to disk): the received / recovered split
of the batches (all count as received), duplicates the recorder dropped before writing (only
duplicates on disk are counted), the recorder's error lines (replaced by one line saying the manifest
was rebuilt), ``git_rev`` (``"unknown"``). :func:`comparable` is the part a rebuild reproduces
exactly; ``tests/pipeline/test_reindex.py`` checks it against a recorder's own manifest.

Holds the run's lock (:mod:`pipeline.runlock`): a live recorder refuses it (and vice versa).
Exit code: 0 rebuilt, 2 bad input (no run there, no segment reads, another writer holds the lock);
segments damaged in part are read as far as they read and named in the manifest's ``errors``.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tyro.conf import Positional

from pipeline.archive.errors import ArchiveError
from pipeline.cliutil import entry_point, parse
from pipeline.errors import UserError
from schemas import RunManifest, SchemaError, decode_event

__all__ = ["ReindexConfig", "comparable", "main", "rebuild", "reindex", "spool_dirs"]


@dataclass(frozen=True)
class ReindexConfig:
    """Rebuild a run's manifest.json from its segments (and its collectors' spools)."""

    run: Positional[Path]
    """The run directory (``runs/<run_id>``)."""
    spools: tuple[Path, ...] = ()
    """Spool segments or directories to read stop events from (default: ``RUN/logs/spool-*`` if any)."""
    dry_run: bool = False
    """Print what would be written, write nothing."""


def spool_dirs(run_dir: Path) -> tuple[Path, ...]:
    """The spool folders ``loco launch`` gives its collectors inside ``run_dir`` (``logs/spool-*``)."""
    return tuple(sorted(p for p in (run_dir / "logs").glob("spool-*") if p.is_dir()))


def _spool_files(paths: tuple[Path, ...]) -> list[Path]:
    files: list[Path] = []
    for path in paths:
        if path.is_dir():
            files += sorted(path.rglob("*.mcap"))
        elif path.is_file():
            files.append(path)
        else:
            raise UserError(f"no such spool: {path}")
    return files


def rebuild(run_dir: Path | str, spools: tuple[Path, ...] | None = None) -> tuple[RunManifest, dict[str, Any]]:
    """The manifest rebuilt from ``run_dir``'s segments (and ``spools``; ``None``: :func:`spool_dirs`),
    and a report ``{"per_collector": {cid: {"in_spools": n, ...}}, "spools": n}``. Writes nothing."""
    from pipeline.archive.reader import open_run
    from pipeline.record import RecordConfig, Recorder, peek_batch

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise UserError(f"{run_dir} is not a run directory")
    try:
        run = open_run(run_dir, strict=False, warn=False)
    except ArchiveError as err:
        raise UserError(str(err)) from None
    assert run.run_id is not None
    created, recorder_config = run.recorder_metadata()
    recorder = Recorder(RecordConfig(run_id=run.run_id, out=run_dir.parent), prog="loco reindex")
    recorder.run_dir = run_dir  # the folder may be named otherwise than its run (a copy, a rename)
    recorder._last_report = float("inf")  # its stderr lines are this command's: one error below at most
    recorder.restore(run)
    reports = [run.reports.get(s) for s in run.segments]
    if not any(r is not None and r.messages for r in reports):  # nothing to derive a manifest from
        first = next((r.error for r in reports if r is not None and r.error), "no message")
        raise UserError(f"{run_dir}: no segment of run {run.run_id!r} reads ({first}); nothing written")
    damaged = [f"{s.name}: {r.error}" for s, r in zip(run.segments, reports) if r is not None and r.error]
    recorder.errors = []  # restore()'s notes (the unreadable manifest, damaged segments): said below instead
    if created:
        recorder.created_unix_ns = created
    # the spools: how far each collector published (their stop events), which missing seqs they hold
    spool_paths = spool_dirs(run_dir) if spools is None else tuple(spools)
    files = _spool_files(spool_paths)
    spooled: dict[str, set[int]] = {}
    for path in files:
        try:
            spool = open_run(path, strict=False, warn=False)
            records = list(spool.iter_raw(("tx", "ev")))
        except ArchiveError as err:
            raise UserError(f"spool {path}: {err}") from None
        for _, info, message in records:
            if not info.collector_id:
                continue
            if info.kind == "tx":
                try:
                    spooled.setdefault(info.collector_id, set()).add(peek_batch(message.data)[0])
                except Exception:
                    continue
                continue
            try:
                event = decode_event(bytes(message.data))
            except SchemaError:
                continue
            if event.run_id == run.run_id and event.kind == "stop":
                state = recorder._collector(event.collector_id)
                state.announced_seq = max(state.announced_seq, int(event.data["last_seq"]))
    finished = all(r is not None and r.complete and not r.error for r in reports)
    manifest = recorder.manifest(finished=finished)
    config = dict(manifest.config)
    if recorder_config is not None:
        config["recorder"] = recorder_config
    errors = (*manifest.errors, *damaged,
              f"manifest rebuilt by `loco reindex` from {len(run.segments)} segment(s)"
              + (f" and {len(files)} spool file(s)" if files else ""))
    manifest = dataclasses.replace(manifest, git_rev="unknown", config=config, errors=errors)
    per: dict[str, Any] = {}
    for cid, account in manifest.collectors.items():
        gaps = {s for a, b in account.gaps for s in range(a, b + 1)}
        per[cid] = {"batches": account.received + account.recovered, "missing": account.missing,
                    "last_seq": account.last_seq, "stopped": account.stopped,
                    "in_spools": len(gaps & spooled.get(cid, set()))}
    return manifest, {"spools": len(files), "per_collector": per}


def comparable(manifest: RunManifest) -> dict[str, Any]:
    """What :func:`rebuild` reproduces exactly of a recorder's manifest (see the module docstring)."""
    config = manifest.config
    return {
        "run_id": manifest.run_id, "ctrl_dt": manifest.ctrl_dt, "sim_dt": manifest.sim_dt,
        "obs_dim": manifest.obs_dim, "obs_extras": list(manifest.obs_extras), "segments": list(manifest.segments),
        "finished": manifest.finished, "layout": config.get("layout"), "collectors_config": config.get("collectors"),
        "recorder": config.get("recorder"),
        "collectors": {cid: {"batches": a.received + a.recovered, "transitions": a.transitions, "last_seq": a.last_seq,
                             "gaps": [list(g) for g in a.gaps], "missing": a.missing, "quarantined": a.quarantined,
                             "stopped": a.stopped, "lost": a.lost}
                       for cid, a in sorted(manifest.collectors.items())},
    }


def reindex(run_dir: Path | str, spools: tuple[Path, ...] | None = None, dry_run: bool = False) -> dict[str, Any]:
    """Rebuild and (unless ``dry_run``) write ``run_dir/manifest.json`` atomically, under the run's lock."""
    from pipeline.runlock import RunLock

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise UserError(f"{run_dir} is not a run directory")
    with RunLock(run_dir, "loco reindex"):
        manifest, report = rebuild(run_dir, spools)
        path = run_dir / "manifest.json"
        if not dry_run:
            tmp = path.with_name(f".manifest.json.{os.getpid()}.tmp")
            try:
                tmp.write_text(manifest.to_json())
                os.replace(tmp, path)
            except OSError:
                tmp.unlink(missing_ok=True)
                raise
    accounts = manifest.collectors.values()
    return {"run": str(run_dir), "written": not dry_run, "segments": len(manifest.segments),
            "finished": manifest.finished, "collectors": len(manifest.collectors),
            "batches": sum(a.received + a.recovered for a in accounts),
            "transitions": sum(a.transitions for a in accounts), "missing": sum(a.missing for a in accounts),
            **report}


@entry_point("loco reindex")
def main(argv: list[str]) -> int:
    """``loco reindex``: prints one JSON line with what the rebuilt manifest says."""
    cfg = parse(ReindexConfig, argv, "loco reindex")
    result = reindex(cfg.run, cfg.spools or None, cfg.dry_run)
    print(json.dumps(result, sort_keys=True))
    return 0
