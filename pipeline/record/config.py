"""``loco record``'s flags: one frozen dataclass, its field docstrings are ``--help``."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import tyro

from pipeline.bus import BusConfig


@dataclass(frozen=True)
class RecordConfig:
    """Record a run's transition batches and events from Zenoh into MCAP segments."""

    run_id: str = "dev"
    """Run to record (subscribes to ``loco/<run_id>/...``)."""
    out: Path = Path("runs")
    """Parent directory; segments and manifest.json go to ``<out>/<run_id>/``."""
    history: int = 256
    """Batches to fetch from each collector's cache when it is (re)discovered (late join / restart)."""
    compression: Literal["zstd", "lz4", "none"] = "lz4"
    """MCAP chunk compression."""
    chunk_mb: float = 4.0
    """Uncompressed chunk size (MiB)."""
    segment_mb: float = 256.0
    """Rotate to a new segment at this size (MiB)."""
    segment_s: float = 600.0
    """Rotate to a new segment at this age (s)."""
    flush_s: float = 1.0
    """Flush the open chunk at least this often (s): what a killed recorder can lose from disk."""
    manifest_s: float = 1.0
    """Rewrite manifest.json this often (s)."""
    queue_size: int = 64
    """Messages buffered between Zenoh's callbacks and validation before Zenoh is back-pressured."""
    write_queue: int = 8
    """Validated messages buffered before the MCAP writer thread."""
    until_collectors_stop: int | None = None
    """Exit once this many collectors sent stop (or were lost) and nothing they published is missing."""
    recovery_period_s: float = 1.0
    """Zenoh recovery: query each collector's cache this often (s) for batches after the last received."""
    replay_after_s: float = 1.0
    """Ask a collector to re-send (``loco/<run>/replay/<collector>``) batches missing this long (s)."""
    lost_grace_s: float = 10.0
    """With --until-collectors-stop: a lost collector counts as finished only after this long (s)
    without its liveliness token (a collector cut off by a network partition comes back)."""
    stop_grace_s: float = 10.0
    """With --until-collectors-stop: how long to wait for missing batches after the last stop (s)."""
    ack_wait_s: float = 2.0
    """With --until-collectors-stop, once done: keep confirming (``loco/<run>/ack/<collector>``) to the
    stopped collectors until they have left (liveliness token gone), at most this long (s)."""
    seq_window: int = 1 << 20
    """A batch whose seq is more than this beyond the highest seq seen (or announced by heartbeat / stop)
    from its collector is quarantined as implausible, not counted as a gap (a forged seq 1e9)."""
    max_payload_mb: float = 16.0
    """Payloads larger than this (MiB) are quarantined by reference (size, sender key, sha256), not
    copied; the largest real batch (``--envs 256 --batch 64``) is ~9 MiB."""
    seconds: float | None = None
    """Exit after this long (s)."""
    attach_mjcf: bool = True
    """Attach the Go1 MJCF to every segment."""
    bus: Annotated[BusConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=BusConfig)
