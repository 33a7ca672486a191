"""``loco replay runs/<id>``: publish a recording back onto the bus, as ``ros2 bag play`` does.

Every transition batch and event of the recording goes out again, in file order (the order the
recorder received them), under a new run id, from one publisher per recorded collector: the same
collector ids, the same batch sequence numbers and rows (the header's ``run_id`` is rewritten, the
columns are unchanged), the same event kinds and data (events get a fresh time stamp). A recorder
(``loco record --run-id NEW``), ``loco learn --follow`` on that recorder's folder, or any other
subscriber can then be driven from an archive::

    loco record --run-id r1-replay --until-collectors-stop 2 &
    loco replay runs/r1 --run-id r1-replay                     # as fast as possible
    loco replay runs/r1 --run-id r1-replay --rate recorded     # at the recorded rate (--speed 2: twice)

Replayed collectors are ordinary publishers (advanced publisher with cache, liveliness token, the
replay queryable for gaps, recorder acks): after the stop events the command waits up to
``--linger-s`` for a recorder to confirm every batch, as a collector does. Prints one JSON line.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import tyro
from tqdm import tqdm
from tyro.conf import Positional

from collectors.publisher import CollectorBus
from pipeline.archive.errors import ArchiveError
from pipeline.archive.reader import open_run
from pipeline.bus import BusConfig, open_session
from pipeline.cliutil import entry_point, parse
from pipeline.errors import UserError
from schemas import ID_PATTERN, decode, decode_event, encode_columns, to_numpy

__all__ = ["ReplayConfig", "main", "replay"]


@dataclass(frozen=True)
class ReplayConfig:
    """Publish a recording's batches and events onto the bus under a new run id."""

    run: Annotated[Positional[Path], tyro.conf.arg(metavar="RUN")]
    """The run folder (or one .mcap segment) to replay."""
    run_id: str | None = None
    """Run id to publish under (default ``<recorded id>-replay``)."""
    rate: Literal["max", "recorded"] = "max"
    """``max``: as fast as the bus takes it; ``recorded``: at the recording's pace (its log times)."""
    speed: float = 1.0
    """With ``--rate recorded``: play this many times faster."""
    start_delay_s: float = 1.0
    """Wait this long after declaring the publishers, so subscribers discover them first (s)."""
    linger_s: float = 10.0
    """After the last stop event, wait at most this long for a recorder to confirm every batch (s)."""
    progress: bool = True
    """Show a progress bar (on a terminal)."""
    bus: Annotated[BusConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=BusConfig)
    """Zenoh session options."""


def replay(cfg: ReplayConfig) -> dict[str, object]:
    """Publish the recording; returns ``{"run_id", "source", "batches", "transitions", "events", "acked"}``."""
    if cfg.speed <= 0:
        raise UserError("--speed must be > 0")
    try:
        run = open_run(cfg.run)
        collectors = run.collectors
    except ArchiveError as err:
        raise UserError(str(err)) from None
    new_id = cfg.run_id or f"{run.run_id}-replay"
    if not ID_PATTERN.fullmatch(new_id):
        raise UserError(f"--run-id {new_id!r} must match {ID_PATTERN.pattern}")
    if new_id == run.run_id:
        raise UserError(f"--run-id {new_id!r} is the recorded run's own id; replay under a new one")
    if not collectors:
        raise UserError(f"{cfg.run} holds no collector's data")
    session = open_session(cfg.bus)
    buses: dict[str, CollectorBus] = {}
    counts = {"batches": 0, "transitions": 0, "events": 0}
    try:
        for c in collectors:  # header fields are unused by put_encoded; placeholders that pass validation
            bus = CollectorBus(session, new_id, c, obs_dim=1, policy_id="replay", reward_terms=("replay",))
            bus.flush()  # no publish thread: batches and events go out from this thread, in file order
            buses[c] = bus
        time.sleep(max(0.0, cfg.start_delay_s))
        first_log: int | None = None
        start = time.monotonic()
        bar = tqdm(desc="replay", unit="msg", disable=None if cfg.progress else True, dynamic_ncols=True)
        for _, info, message in run.iter_raw(("tx", "ev")):
            if cfg.rate == "recorded":
                first_log = message.log_time if first_log is None else first_log
                due = start + (message.log_time - first_log) / 1e9 / cfg.speed
                time.sleep(max(0.0, due - time.monotonic()))
            bus = buses[str(info.collector_id)]
            if info.kind == "tx":
                header, batch = decode(message.data)
                payload = encode_columns(dataclasses.replace(header, run_id=new_id), to_numpy(batch))
                bus.stats.last_seq = header.seq - 1  # the recorded seq, gaps included
                bus.put_encoded(header.seq, payload, batch.num_rows)
                counts["batches"] += 1
                counts["transitions"] += batch.num_rows
            else:
                event = decode_event(message.data)
                bus.event(event.kind, event.data)
                counts["events"] += 1
            bar.update()
        bar.close()
        deadline = time.monotonic() + max(0.0, cfg.linger_s)
        acked = {c: bus.wait_acked(max(0.0, deadline - time.monotonic())) for c, bus in buses.items()}
    finally:
        for bus in buses.values():
            bus.close()
        session.close()
    return {"run_id": new_id, "source": str(cfg.run), **counts, "acked": acked}


@entry_point("loco replay")
def main(argv: list[str]) -> int:
    """``loco replay RUN [--run-id NEW] [--rate max|recorded]``: prints one JSON line."""
    cfg = parse(ReplayConfig, argv, "loco replay", description=__doc__.split("\n\n")[0])
    result = replay(cfg)
    print(json.dumps(result), flush=True)
    if not all(result["acked"].values()):  # type: ignore[union-attr]
        print("loco replay: warning: no recorder confirmed every batch of "
              f"{[c for c, ok in result['acked'].items() if not ok]} within --linger-s", file=sys.stderr)  # type: ignore[union-attr]
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
