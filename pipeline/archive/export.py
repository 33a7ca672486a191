"""``loco export <run> [--format parquet|lerobot|foxglove] [--out DIR] [--collectors C ...]``: a run as a
partitioned Parquet dataset (this module), a LeRobot v3.0 dataset (:mod:`pipeline.archive.lerobot`) or a
Foxglove MCAP that plays in sim time (:mod:`pipeline.archive.foxglove`). ``--collectors`` /
``--exclude-collectors`` pick collectors as ``loco learn`` does (:mod:`pipeline.archive.select`).

One row per transition: the batch fields (vector fields as fixed-size lists) plus ``seq``,
``policy_id`` and ``log_time_ns`` of the batch. Hive partitioning by ``collector_id`` and
``episode_bucket = episode_id // episode_bucket_size``, so readers can filter on both without
opening other files::

    import pyarrow.dataset as ds
    from pipeline.archive.export import PARTITION_SCHEMA   # or partitioning="hive" (buckets as int32)
    data = ds.dataset("runs/run-1/parquet", format="parquet",
                      partitioning=ds.partitioning(PARTITION_SCHEMA, flavor="hive"))
    table = data.to_table(filter=(ds.field("collector_id") == "c0") & (ds.field("episode_bucket") == 0))

The dataset schema metadata carries ``loco.run_id``, ``loco.obs_dim``, ``loco.reward_terms``,
``loco.joint_names`` (the 12 joints, the order of every 12-wide column) and ``loco.units`` (column ->
unit, from :data:`schemas.FIELDS`); each field's own metadata holds its ``unit`` and ``doc``.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as ds
import tyro
from tqdm import tqdm
from tyro.conf import Positional

from pipeline.archive.errors import ArchiveError
from pipeline.archive.mcapio import SegmentReader
from pipeline.archive.reader import Run, open_run
from pipeline.archive.select import CollectorSelection
from pipeline.cliutil import entry_point, parse
from pipeline.sim import go1_constants as go1
from schemas import FIELD_NAMES, FIELDS_BY_NAME, BatchHeader

__all__ = ["ExportConfig", "export_parquet", "main"]

_FIELD_META = {f.name: {b"unit": f.unit.encode(), b"doc": f.doc.encode()} for f in FIELDS_BY_NAME.values()}
"""Per-column Parquet field metadata: unit and meaning."""
PARTITION_SCHEMA = pa.schema([("collector_id", pa.string()), ("episode_bucket", pa.int64())])


@dataclass(frozen=True)
class ExportConfig:
    """Export a run (directory or .mcap file) to a partitioned dataset."""

    path: Positional[Path]
    """Run directory (runs/<run_id>) or .mcap file."""
    format: Literal["parquet", "lerobot", "foxglove"] = "parquet"
    """``parquet``: hive-partitioned transitions; ``lerobot``: LeRobot v3.0 dataset (chunked data/ and
    meta/episodes/ Parquet, meta/info.json, stats.json, tasks.parquet); ``foxglove``: per-link frame
    transforms, a scene of the Go1's geoms, joint states, contacts as Foxglove channels in sim time (MCAP)."""
    out: Path | None = None
    """Output (default: <run>/parquet, <run>/lerobot, <run>/foxglove/<run_id>.mcap)."""
    select: Annotated[CollectorSelection, tyro.conf.OmitArgPrefixes] = field(default_factory=CollectorSelection)
    """Which collectors of the run to export (``--collectors`` / ``--exclude-collectors``), as ``loco learn``."""
    episode_bucket_size: int = 100
    """Parquet: episodes per partition bucket: episode_bucket = episode_id // this."""
    per_robot: bool = False
    """Foxglove: one file per robot (``<run_id>.<collector>.env<k>.mcap`` in --out, a folder), each robot at
    the origin, instead of one file with the robots on a grid."""
    grid_spacing: float = 2.0
    """Foxglove: distance (m) between neighbouring robots' origins in one file (said in the file's metadata)."""
    data_file_mb: float = 100.0
    """LeRobot: a data file is closed once it holds this many MiB (LeRobot's data_files_size_in_mb)."""
    overwrite: bool = False
    """Replace an existing, non-empty output directory."""
    lenient: bool = False
    """Export what reads from damaged segments instead of stopping at the first lost data."""
    progress: bool = True
    """Show a progress bar (on a terminal)."""


def _total_batches(run: Run) -> int | None:
    """Number of transition-batch messages from the segment statistics, if every segment has them."""
    total = 0
    for segment in run.segments:
        reader = SegmentReader(segment, strict=False)
        counted = None
        for _ in reader.records():  # indexed readers yield the summary's channels first, then stop here
            if reader.statistics is not None:
                stats, channels = reader.statistics, reader.channels
                counted = sum(n for cid, n in stats.channel_message_counts.items()
                              if cid in channels and "/tx/" in channels[cid].topic)
            break
        if counted is None:
            return None
        total += counted
    return total


def _parquet_safe(column: pa.Array) -> pa.Array:
    """``column``, with a zero-width ``fixed_size_list<T, 0>`` (a run without reward terms, schema v1) as
    ``list<T>`` of empty lists: pyarrow writes the fixed-size form to Parquet but cannot read it back
    ("Expected all lists to be of size=0"); the variable-size form round-trips, one empty list a row."""
    if pa.types.is_fixed_size_list(column.type) and column.type.list_size == 0:
        return column.cast(pa.list_(column.type.value_field))
    return column


def _rows(header: BatchHeader, batch: pa.RecordBatch, log_time: int, bucket_size: int) -> pa.RecordBatch:
    n = batch.num_rows
    episode = batch.column("episode_id")
    extra = {
        "seq": pa.array([header.seq] * n, pa.int64()),
        "policy_id": pa.array([header.policy_id] * n, pa.string()),
        "log_time_ns": pa.array([log_time] * n, pa.int64()),
        "collector_id": pa.array([header.collector_id] * n, pa.string()),
        "episode_bucket": pc.divide(episode, pa.scalar(bucket_size, pa.int64())),
    }
    arrays = [_parquet_safe(batch.column(name)) for name in FIELD_NAMES] + list(extra.values())
    names = list(FIELD_NAMES) + list(extra)
    batch = pa.RecordBatch.from_arrays(arrays, names=names)
    fields = [f.with_metadata(_FIELD_META[f.name]) if f.name in _FIELD_META else f for f in batch.schema]
    return pa.RecordBatch.from_arrays(batch.columns, schema=pa.schema(fields))


def export_parquet(
    path: Path | str, out: Path | str | None = None, *, episode_bucket_size: int = 100, overwrite: bool = False,
    strict: bool = True, progress: bool = False, collectors: tuple[str, ...] | None = None,
) -> dict[str, object]:
    """Write the run at ``path`` as a hive-partitioned Parquet dataset in ``out``.

    Returns ``{"out", "rows", "batches", "files"}``; ``collectors``: only these (default all). The
    dataset is written next to ``out`` and renamed into place when complete, so a failed export leaves
    no partial dataset. Raises
    :class:`ArchiveError` for an existing output (unless ``overwrite``), an empty run, or batches whose
    column widths differ.
    """
    if episode_bucket_size < 1:
        raise ArchiveError("episode_bucket_size must be >= 1")
    run = open_run(path, strict=strict)
    base = run.path if run.path.is_dir() else run.path.parent
    out_dir = Path(out) if out is not None else base / "parquet"
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())) and not overwrite:
        raise ArchiveError(f"{out_dir} exists and is not empty (pass --overwrite to replace it)")
    staging = out_dir.with_name(f".{out_dir.name}.partial")  # renamed into place once complete
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)  # OSError (read-only, not a directory, ...) here, not in Arrow's threads
    (staging / ".probe").write_bytes(b"")
    (staging / ".probe").unlink()
    counts = {"rows": 0, "batches": 0}
    schema_holder: list[pa.Schema] = []
    total = _total_batches(run) if progress else None
    bar = tqdm(total=total, unit="batch", desc="export", disable=None if progress else True)

    def batches() -> Iterator[pa.RecordBatch]:
        for record in run.iter_batch_records(collectors):
            header = record.header
            rows = _rows(header, record.batch, record.log_time_ns, episode_bucket_size)
            if not schema_holder:
                meta = {
                    b"loco.run_id": (run.run_id or header.run_id).encode(),
                    b"loco.obs_dim": str(header.obs_dim).encode(),
                    b"loco.reward_terms": json.dumps(list(header.reward_terms)).encode(),
                    b"loco.joint_names": json.dumps(list(go1.JOINT_NAMES)).encode(),
                    b"loco.units": json.dumps({n: FIELDS_BY_NAME[n].unit for n in FIELD_NAMES}).encode(),
                }
                schema_holder.append(rows.schema.with_metadata(meta))
            elif rows.schema.remove_metadata() != schema_holder[0].remove_metadata():
                raise ArchiveError(
                    f"batch {header.collector_id}/{header.seq} has other column widths than the first batch "
                    "(different obs_dim or reward terms); export collectors separately"
                )
            counts["rows"] += rows.num_rows
            counts["batches"] += 1
            bar.update(1)
            yield rows.replace_schema_metadata(schema_holder[0].metadata)

    iterator = batches()
    try:
        first = next(iterator)
    except StopIteration:
        bar.close()
        shutil.rmtree(staging, ignore_errors=True)
        raise ArchiveError(f"{run.path} holds no transition batch") from None
    except BaseException:
        bar.close()
        shutil.rmtree(staging, ignore_errors=True)
        raise
    files: list[str] = []

    def chained() -> Iterator[pa.RecordBatch]:
        yield first
        yield from iterator

    try:
        ds.write_dataset(
            chained(), staging, schema=schema_holder[0], format="parquet",
            partitioning=ds.partitioning(PARTITION_SCHEMA, flavor="hive"),
            basename_template="part-{i}.parquet", existing_data_behavior="overwrite_or_ignore",
            file_visitor=lambda written: files.append(written.path), use_threads=False,
            max_rows_per_group=64 * 1024, min_rows_per_group=4 * 1024,
        )
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    finally:
        bar.close()
    if out_dir.is_dir():
        shutil.rmtree(out_dir)
    elif out_dir.exists():
        out_dir.unlink()
    staging.rename(out_dir)
    return {"out": str(out_dir), "rows": counts["rows"], "batches": counts["batches"], "files": len(files)}


@entry_point("loco export")
def main(argv: list[str]) -> int:
    """``loco export``: prints one JSON line ``{"out", "rows", "batches", "files"}``."""
    cfg = parse(ExportConfig, argv, "loco export")
    collectors = None
    if not cfg.select.everything:
        collectors = cfg.select.resolve(open_run(cfg.path, strict=not cfg.lenient).collectors)
    if cfg.format == "lerobot":
        from pipeline.archive.lerobot import export_lerobot

        result = export_lerobot(cfg.path, cfg.out, overwrite=cfg.overwrite, strict=not cfg.lenient,
                                progress=cfg.progress, collectors=collectors, data_file_mb=cfg.data_file_mb)
    elif cfg.format == "foxglove":
        from pipeline.archive.foxglove import export_foxglove

        result = export_foxglove(cfg.path, cfg.out, overwrite=cfg.overwrite, strict=not cfg.lenient,
                                 collectors=collectors, per_robot=cfg.per_robot, grid_spacing=cfg.grid_spacing)
    else:
        result = export_parquet(
            cfg.path, cfg.out, episode_bucket_size=cfg.episode_bucket_size, overwrite=cfg.overwrite,
            strict=not cfg.lenient, progress=cfg.progress, collectors=collectors,
        )
    print(json.dumps(result, sort_keys=True))
    return 0
