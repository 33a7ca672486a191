"""``loco info <run dir | file.mcap> [--json]``: what a run archive holds.

Reports segments (size, chunks, compression ratio = uncompressed / compressed chunk bytes, state),
duration (first to last receive time), collectors (batches, transitions, episodes, sequence gaps
recomputed from the batch headers seen and, next to them, the recorder's account from
``manifest.json``), schema versions as written on the wire, events and quarantined messages.

Damaged input (no footer, a cut or corrupt record) is counted as far as it reads; the command then
prints what it counted, one line on stderr naming the problem, and exits 1. A path that does not
exist exits 2. It never prints a traceback for bad files.
"""

from __future__ import annotations

import json
import sys
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from tyro.conf import Positional

from pipeline.archive import layout
from pipeline.archive.mcapio import INDEX_DAMAGED, SegmentReader
from pipeline.archive.reader import open_run
from pipeline.cliutil import entry_point, parse
from schemas import SchemaError, decode, decode_event

__all__ = ["InfoConfig", "main", "run_problem", "seq_gaps", "summarize"]


@dataclass(frozen=True)
class InfoConfig:
    """Summarise a run directory or one MCAP segment."""

    path: Positional[Path]
    """Run directory (runs/<run_id>) or .mcap file."""
    json: bool = False
    """Print one JSON object (for scripts) instead of tables."""


def seq_gaps(seqs: Iterable[int], last_seq: int = -1) -> tuple[list[tuple[int, int]], int, int]:
    """``(gaps, missing, duplicates)`` of sequence numbers that should be ``0..max(max(seqs), last_seq)``.

    ``gaps`` are sorted inclusive ``(first, last)`` ranges of numbers never seen, ``missing`` their total
    size, ``duplicates`` the number of repeats.
    """
    values = np.fromiter(seqs, np.int64)
    unique = np.unique(values)
    duplicates = int(len(values) - len(unique))
    top = max(int(unique[-1]) if len(unique) else -1, last_seq)
    bounds = np.concatenate([[-1], unique, [top + 1]])
    starts = bounds[:-1] + 1
    ends = bounds[1:] - 1
    keep = ends >= starts
    gaps = [(int(a), int(b)) for a, b in zip(starts[keep], ends[keep])]
    return gaps, int(sum(b - a + 1 for a, b in gaps)), duplicates


@dataclass
class _Collector:
    batches: int = 0
    transitions: int = 0
    episodes: set[int] = field(default_factory=set)
    seqs: list[int] = field(default_factory=list)
    quarantined: int = 0
    undecodable: int = 0
    events: int = 0
    announced_last_seq: int = -1
    policies: dict[str, None] = field(default_factory=dict)
    """Policy ids of its batches (and start event), in first-seen order."""


def _wire_version(data: memoryview) -> str:
    try:
        metadata = pa.ipc.open_stream(pa.py_buffer(data)).schema.metadata or {}
        return metadata.get(b"loco.version", b"?").decode("utf-8", "replace")
    except Exception:
        return "?"


def summarize(path: Path | str) -> dict[str, Any]:
    """Everything ``loco info`` reports, as a JSON-ready dict (see the module docstring).

    Never raises for damaged segments: their problems are in ``errors`` and ``segments[i].error``.
    Raises :class:`~pipeline.archive.errors.ArchiveError` for a path that is not a run at all.
    """
    run = open_run(path, strict=False, warn=False)  # an unreadable manifest is one of `errors`
    collectors: dict[str, _Collector] = {}
    versions: Counter[str] = Counter()
    reasons: Counter[str] = Counter()
    event_kinds: Counter[str] = Counter()
    schemas: set[tuple[str, str]] = set()
    segments: list[dict[str, Any]] = []
    errors: list[str] = []
    run_ids: set[str] = set()
    times: list[int] = []

    def coll(cid: str) -> _Collector:
        return collectors.setdefault(cid, _Collector())

    for segment in run.segments:
        reader = SegmentReader(segment, strict=False)
        start = end = None
        for channel, message in reader.messages():
            start = message.log_time if start is None else min(start, message.log_time)
            end = message.log_time if end is None else max(end, message.log_time)
            info = layout.parse_topic(channel.topic)
            if info is None:
                continue
            run_ids.add(info.run_id)
            if info.kind == "tx":
                c = coll(info.collector_id or "?")
                try:
                    header, batch = decode(message.data)
                except SchemaError:
                    c.undecodable += 1
                    continue
                c.batches += 1
                c.transitions += batch.num_rows
                c.seqs.append(header.seq)
                c.policies.setdefault(header.policy_id, None)
                c.episodes.update(np.unique(batch.column("episode_id").to_numpy()).tolist())
                versions[_wire_version(message.data)] += 1
            elif info.kind == "ev":
                c = coll(info.collector_id or "?")
                try:
                    event = decode_event(message.data)
                except SchemaError:
                    c.undecodable += 1
                    continue
                c.events += 1
                event_kinds[event.kind] += 1
                if event.kind == "start":
                    c.policies.setdefault(str(event.data["policy_id"]), None)
                elif event.kind == "stop":
                    c.announced_last_seq = max(c.announced_last_seq, int(event.data["last_seq"]))
            else:
                try:
                    quarantined = layout.decode_quarantine(message.data)
                except ValueError:
                    reasons["(bad envelope)"] += 1
                    continue
                reasons[quarantined.reason] += 1
                if quarantined.collector_id:
                    coll(quarantined.collector_id).quarantined += 1
        report = reader.report
        assert report is not None
        schemas.update((s.name, s.encoding) for s in reader.schemas.values())
        if start is not None and end is not None:
            times += [start, end]
        if report.error:
            errors.append(f"{segment.name}: {report.error}")
        elif report.index_damaged:
            errors.append(f"{segment.name}: damaged (recoverable): {INDEX_DAMAGED}")
        elif not report.complete:
            errors.append(f"{segment.name}: unfinished (no footer)")
        segments.append({
            "name": segment.name,
            "recovered": segment.name.endswith(".recovered.mcap"),  # loco recover's copy, read in place
            "bytes": report.file_bytes,
            "complete": report.complete,
            "messages": report.messages,
            "chunks": report.chunks,
            "bad_chunks": report.bad_chunks,
            "compressed_bytes": report.compressed_bytes,
            "uncompressed_bytes": report.uncompressed_bytes,
            "compression_ratio": _ratio(report.uncompressed_bytes, report.compressed_bytes),
            "start_ns": start or 0,
            "end_ns": end or 0,
            "dropped_bytes": report.dropped_bytes,
            "error": report.error,
            "index_damaged": report.index_damaged,
        })

    manifest = run.manifest
    if run.manifest_problem is not None:
        errors.append(f"{run.manifest_problem}: read from the segments; rebuild it with `loco reindex {run.path}`")
    if manifest is not None and run.path.is_dir():
        errors += [f"{name}: listed in manifest.json, missing on disk" for name in manifest.segments
                   if not (run.path / name).is_file()]
    accounts = manifest.collectors if manifest else {}
    out_collectors: dict[str, Any] = {}
    for cid in sorted(set(collectors) | set(accounts)):
        c = collectors.get(cid, _Collector())
        account = accounts.get(cid)
        last = max(c.announced_last_seq, account.last_seq if account else -1)
        gaps, missing, duplicates = seq_gaps(c.seqs, last)
        out_collectors[cid] = {
            "policy_id": ",".join(c.policies) or None,
            "batches": c.batches,
            "transitions": c.transitions,
            "episodes": len(c.episodes),
            "first_seq": min(c.seqs) if c.seqs else None,
            "last_seq": max(c.seqs) if c.seqs else None,
            "gaps": [list(g) for g in gaps],
            "missing": missing,
            "duplicates": duplicates,
            "quarantined": c.quarantined,
            "undecodable": c.undecodable,
            "events": c.events,
            "manifest": account.to_dict() if account else None,
        }
    compressed = sum(s["compressed_bytes"] for s in segments)
    uncompressed = sum(s["uncompressed_bytes"] for s in segments)
    run_id = run.run_id or (next(iter(run_ids)) if len(run_ids) == 1 else None)
    return {
        "path": str(run.path),
        "run_id": run_id,
        "complete": not errors,
        "finished": manifest.finished if manifest else None,
        "segments": segments,
        "totals": {
            "segments": len(segments),
            "bytes": sum(s["bytes"] for s in segments),
            "messages": sum(s["messages"] for s in segments),
            "chunks": sum(s["chunks"] for s in segments),
            "compressed_bytes": compressed,
            "uncompressed_bytes": uncompressed,
            "compression_ratio": _ratio(uncompressed, compressed),
            "duration_s": (max(times) - min(times)) / 1e9 if times else 0.0,
            "collectors": len(out_collectors),
            "batches": sum(c["batches"] for c in out_collectors.values()),
            "transitions": sum(c["transitions"] for c in out_collectors.values()),
            "episodes": sum(c["episodes"] for c in out_collectors.values()),
            "events": sum(event_kinds.values()),
            "quarantined": sum(reasons.values()),
            "missing": sum(c["missing"] for c in out_collectors.values()),
        },
        "schema_versions": {f"v{v}": n for v, n in sorted(versions.items())},
        "schemas": [{"name": n, "encoding": e} for n, e in sorted(schemas)],
        "collectors": out_collectors,
        "events": dict(sorted(event_kinds.items())),
        "quarantine_reasons": dict(reasons.most_common()),
        "errors": errors,
    }


def run_problem(path: Path | str) -> str | None:
    """One line naming why the run at ``path`` cannot be read as a whole (an unreadable
    ``manifest.json``, a segment that is not MCAP or lost data), or ``None`` when it reads cleanly.
    An unfinished segment (no footer, nothing lost) is not a problem here."""
    from pipeline.archive.errors import ArchiveError
    from schemas import RunManifest

    path = Path(path)
    manifest = path / "manifest.json"
    if path.is_dir() and manifest.exists():
        try:
            RunManifest.from_json(manifest.read_text())
        except (SchemaError, OSError, UnicodeDecodeError) as err:
            return f"{manifest} is unreadable: {' '.join(str(err).split())[:200]}"
    if path.is_dir() and not any(path.glob("*.mcap")):
        return None
    try:
        run = open_run(path, strict=False)
    except ArchiveError as err:
        return str(err)
    for segment in run.segments:
        report = SegmentReader(segment, strict=False).read_report()
        if report.error:
            return f"{segment.name}: {report.error}"
    return None


def _ratio(uncompressed: int, compressed: int) -> float | None:
    return round(uncompressed / compressed, 3) if compressed else None


def _mb(n: int) -> str:
    return f"{n / 1e6:.2f} MB"


def _gaps_text(gaps: list[list[int]], limit: int = 3) -> str:
    if not gaps:
        return "-"
    text = ",".join(f"{a}" if a == b else f"{a}-{b}" for a, b in gaps[:limit])
    return text + (f",+{len(gaps) - limit}" if len(gaps) > limit else "")


def format_table(summary: dict[str, Any]) -> str:
    """The human-readable form of :func:`summarize`'s result."""
    t = summary["totals"]
    ratio = f"{t['compression_ratio']:.2f}x" if t["compression_ratio"] else "-"
    lines = [
        f"run {summary['run_id'] or '?'}  ({summary['path']})",
        f"  segments {t['segments']}   size {_mb(t['bytes'])}   chunks {t['chunks']}   compression {ratio} "
        f"({_mb(t['uncompressed_bytes'])} -> {_mb(t['compressed_bytes'])})",
        f"  duration {t['duration_s']:.1f} s   collectors {t['collectors']}   batches {t['batches']}   "
        f"transitions {t['transitions']}   episodes {t['episodes']}",
        f"  schema versions {', '.join(f'{k}: {n}' for k, n in summary['schema_versions'].items()) or '-'}   "
        f"events {t['events']}   quarantined {t['quarantined']}",
        "",
        f"  {'segment':<28} {'size':>11} {'messages':>9} {'chunks':>7} {'ratio':>6}  state",
    ]
    for s in summary["segments"]:
        state = "complete" if s["complete"] else (f"damaged: {s['error']}" if s["error"] else "unfinished")
        if s.get("index_damaged") and not s["error"]:
            state = "damaged (recoverable)"
        seg_ratio = f"{s['compression_ratio']:.2f}" if s["compression_ratio"] else "-"
        lines.append(
            f"  {s['name']:<28} {_mb(s['bytes']):>11} {s['messages']:>9} {s['chunks']:>7} {seg_ratio:>6}  {state}"
        )
    lines += ["", f"  {'collector':<16} {'policy':<12} {'batches':>8} {'transitions':>12} {'episodes':>9} {'seq':>13} "
              f"{'gaps (seen)':>16} {'gaps (manifest)':>16} {'dup':>4} {'quar':>5}"]
    for cid, c in summary["collectors"].items():
        seq = f"{c['first_seq']}-{c['last_seq']}" if c["first_seq"] is not None else "-"
        manifest = _gaps_text(c["manifest"]["gaps"]) if c["manifest"] else "n/a"
        lines.append(
            f"  {cid:<16} {(c.get('policy_id') or '-'):<12} {c['batches']:>8} {c['transitions']:>12} "
            f"{c['episodes']:>9} {seq:>13} "
            f"{_gaps_text(c['gaps']):>16} {manifest:>16} {c['duplicates']:>4} {c['quarantined']:>5}"
        )
    if summary["quarantine_reasons"]:
        lines += ["", "  quarantine reasons:"]
        lines += [f"    {n:>6}  {reason[:100]}" for reason, n in summary["quarantine_reasons"].items()]
    return "\n".join(lines)


def _problem_line(summary: dict[str, Any]) -> str:
    errors = summary["errors"]
    t = summary["totals"]
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    return (
        f"{errors[0]}{more}; counted {t['messages']} messages, {t['batches']} batches, "
        f"{t['transitions']} transitions (run `loco recover` on damaged segments)"
    )


@entry_point("loco info")
def main(argv: list[str]) -> int:
    """``loco info``: exit 0 for a clean archive, 1 for a damaged or unfinished one, 2 for bad input."""
    cfg = parse(InfoConfig, argv, "loco info")
    summary = summarize(cfg.path)
    print(json.dumps(summary, sort_keys=True) if cfg.json else format_table(summary))
    if summary["errors"]:
        print(f"loco info: error: {_problem_line(summary)}", file=sys.stderr)
        return 1
    return 0
