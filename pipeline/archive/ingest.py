"""``loco ingest SPOOL... --run runs/<id>``: merge collectors' spools into a run, exactly once.

A spool (:mod:`collectors.spool`: ``spool/<run>/<collector>/<run>-NNNN.mcap``, or the directory that
holds it) carries batches and the start / stop events that no recorder confirmed. Every batch is
validated (:func:`schemas.decode`, the run id, the run's pinned layout) and written into a new
segment of the run unless the run already holds that ``(collector, seq)``; events are added unless
the same bytes are already there. The manifest is then rebuilt from what is on disk (as a restarted
recorder does; the ingested batches count as ``recovered``), so it says exactly which seqs are still
missing. Running it again with the same spools adds nothing.

Exit code: 0 merged (or nothing new) and nothing missing, 1 merged but the run still misses batches
(one stderr line names them per collector: the gap), 2 bad input (a spool of another run, not MCAP,
no run there, another process writing the run). An unreadable ``manifest.json`` is rebuilt (one
warning line), never a reason to refuse: the manifest is derived from the segments.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from tyro.conf import Positional

from pipeline.archive.errors import ArchiveError
from pipeline.archive.reader import open_run
from pipeline.cliutil import entry_point, parse
from pipeline.errors import UserError
from schemas import RunManifest, SchemaError, decode, decode_event

__all__ = ["IngestConfig", "ingest", "main"]


@dataclass(frozen=True)
class IngestConfig:
    """Merge collector spools into a run directory, exactly once per (collector, seq)."""

    spools: Positional[tuple[Path, ...]]
    """Spool segments (.mcap) or directories holding them."""
    run: Path = Path("runs/dev")
    """The run directory (``runs/<run_id>``) to merge into."""
    json: bool = False
    """Print the result as one JSON object (it is always one JSON line)."""


def _spool_files(paths: tuple[Path, ...]) -> list[Path]:
    files: list[Path] = []
    for path in paths:
        if path.is_dir():
            found = sorted(path.rglob("*.mcap"))
            if not found:
                raise UserError(f"{path} holds no spool segment (.mcap)")
            files += found
        elif path.is_file():
            files.append(path)
        else:
            raise UserError(f"no such spool: {path}")
    return files


def ingest(spools: tuple[Path, ...], run_dir: Path) -> dict[str, object]:
    """Merge ``spools`` into ``run_dir`` (see the module docstring), holding the run's lock
    (:mod:`pipeline.runlock`: a live recorder refuses it); returns what was done."""
    from pipeline.runlock import RunLock

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise UserError(f"--run {run_dir} is not a run directory")
    with RunLock(run_dir, "loco ingest"):
        return _ingest(spools, run_dir)


def _ingest(spools: tuple[Path, ...], run_dir: Path) -> dict[str, object]:
    from pipeline.archive.writer import SegmentWriter, WriterConfig
    from pipeline.record import RecordConfig, Recorder, peek_batch

    manifest_path = run_dir / "manifest.json"
    old: RunManifest | None = None
    if manifest_path.exists():
        try:
            old = RunManifest.from_json(manifest_path.read_text())
        except (SchemaError, OSError, UnicodeDecodeError):
            old = None  # derived data: rebuilt below from the segments (restore() says so in one line)
    run_id = old.run_id if old is not None else _run_id_on_disk(run_dir)
    layout = (old.config.get("layout") if old is not None else None) or None
    have: set[tuple[str, int]] = set()
    events: set[bytes] = set()
    if any(run_dir.glob(f"{run_id}-*.mcap")):
        run = open_run(run_dir, strict=False, warn=False)
        for _, info, message in run.iter_raw(("tx", "ev")):
            if info.kind == "tx" and info.collector_id:
                try:
                    have.add((info.collector_id, peek_batch(message.data)[0]))
                except Exception:
                    continue
            elif info.kind == "ev":
                events.add(bytes(message.data))
    files = _spool_files(spools)
    new_batches: list[tuple[str, int, bytes]] = []
    new_events: list[tuple[str, bytes]] = []
    rejected: Counter[str] = Counter()
    duplicates = 0
    for path in files:
        try:
            spool = open_run(path, strict=False)
            records = list(spool.iter_raw(("tx", "ev")))
        except ArchiveError as err:
            raise UserError(f"spool {path}: {err}") from None
        report = next(iter(spool.reports.values()), None)
        if report is not None and report.error and not records:
            raise UserError(f"spool {path} is unreadable: {report.error}")
        for _, info, message in records:
            data = bytes(message.data)
            try:
                if info.kind == "tx":
                    header, _ = decode(data)
                    owner, seq = header.collector_id, header.seq
                    if header.run_id != run_id:
                        raise UserError(f"spool {path} holds run {header.run_id!r}, not {run_id!r}")
                    if layout and (header.obs_dim != layout["obs_dim"]
                                   or list(header.reward_terms) != list(layout["reward_terms"])):
                        rejected["layout mismatch"] += 1
                        continue
                    if (owner, seq) in have:
                        duplicates += 1
                        continue
                    have.add((owner, seq))
                    new_batches.append((owner, seq, data))
                else:
                    event = decode_event(data)
                    if event.run_id != run_id:
                        raise UserError(f"spool {path} holds run {event.run_id!r}, not {run_id!r}")
                    if data not in events:
                        events.add(data)
                        new_events.append((event.collector_id, data))
            except SchemaError as err:
                rejected[str(err)[:100]] += 1
    if new_batches or new_events:
        writer = SegmentWriter(run_dir, run_id, WriterConfig(compression="lz4", attach_mjcf=False),
                               run_config={"ingest": [str(p) for p in files]})
        now = time.time_ns()
        for owner, data in new_events:
            writer.write_event(owner, data, now)
        for owner, seq, data in sorted(new_batches, key=lambda b: (b[0], b[1])):
            writer.write_batch(owner, seq, data, now, now)
        writer.close()
    recorder = Recorder(RecordConfig(run_id=run_id, out=run_dir.parent), prog="loco ingest")
    recorder.run_dir = run_dir  # the folder may be named otherwise than its run (a copy, a rename)
    recorder.restore()
    ingested = Counter(owner for owner, _, _ in new_batches)
    for owner, n in ingested.items():
        state = recorder.collectors[owner]
        moved = min(n, state.received)
        state.received -= moved
        state.recovered += moved
    manifest = recorder.manifest(finished=old.finished if old is not None else True)
    history = list(old.config.get("ingested", [])) if old is not None else []
    history.append({"spools": [str(p) for p in files], "batches": len(new_batches), "events": len(new_events),
                    "duplicates": duplicates, "time_unix_ns": time.time_ns()})
    config = {**(old.config if old is not None else {}), "ingested": history}
    config["layout"] = manifest.config.get("layout") or (old.config.get("layout") if old is not None else None)
    errors = tuple(old.errors) if old is not None else manifest.errors
    manifest = dataclasses.replace(manifest, config=config, errors=errors)
    tmp = manifest_path.with_name(f".manifest.json.{os.getpid()}.tmp")
    tmp.write_text(manifest.to_json())
    os.replace(tmp, manifest_path)
    accounts = manifest.collectors.values()
    return {"run": str(run_dir), "spools": len(files), "batches": len(new_batches), "events": len(new_events),
            "duplicates": duplicates, "rejected": sum(rejected.values()), "missing": sum(a.missing for a in accounts),
            "per_collector": {cid: {"ingested": ingested.get(cid, 0), "missing": a.missing, "last_seq": a.last_seq,
                                    "gaps": [list(g) for g in a.gaps], "stopped": a.stopped}
                              for cid, a in manifest.collectors.items()}}


def _run_id_on_disk(run_dir: Path) -> str:
    """The run id the segments' names give (a run whose manifest is unreadable), else the folder's name."""
    from pipeline.archive import layout

    ids = {parsed[0] for p in run_dir.glob("*.mcap") if (parsed := layout.parse_segment_name(p.name))}
    return next(iter(ids)) if len(ids) == 1 else run_dir.name


def gap_line(result: dict[str, object]) -> str | None:
    """One line naming the batches the run still misses after the merge (in no spool), or None."""
    per = result["per_collector"]
    assert isinstance(per, dict)
    parts = []
    for cid, c in sorted(per.items()):
        if c["missing"]:
            ranges = ",".join(f"{a}" if a == b else f"{a}-{b}" for a, b in c["gaps"][:4])
            more = ",..." if len(c["gaps"]) > 4 else ""
            parts.append(f"{cid} {c['missing']} (seq {ranges}{more})")
    if not parts:
        return None
    return (f"the run still misses {result['missing']} batch(es) that no spool given holds: {'; '.join(parts)} "
            "(a collector's summary names the seqs it could not spool)")


@entry_point("loco ingest")
def main(argv: list[str]) -> int:
    """``loco ingest``: prints one JSON line with what was merged."""
    cfg = parse(IngestConfig, argv, "loco ingest")
    result = ingest(cfg.spools, cfg.run)
    print(json.dumps(result, sort_keys=True))
    gap = gap_line(result)
    if gap is not None:
        print(f"loco ingest: {gap}", file=sys.stderr, flush=True)
        return 1
    return 0
