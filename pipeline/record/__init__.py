"""``loco record``: transition batches and events from Zenoh into MCAP segments, with exact accounting.

Subscriptions (all ``zenoh.ext`` where it matters):

* ``loco/<run>/tx/*``: an advanced subscriber with history (a late or restarted recorder fetches up
  to ``--history`` batches from every collector's cache as soon as it detects the publisher) and
  recovery by periodic queries (a gap in Zenoh's sequence numbers is re-requested from the cache, and
  every ``--recovery-period-s`` the cache is asked for anything after the last batch received); a
  sample-miss listener reports what Zenoh could not recover. Gaps that stay open longer than
  ``--replay-after-s`` are asked for again through the collector's own replay queryable
  (``loco/<run>/replay/<collector>``): measured here, Zenoh's history on a restarted recorder
  sometimes returns nothing for a publisher.
* ``loco/<run>/ev/*``: the same for events (start, episode_end, heartbeat, stop, error), with
  heartbeat-based recovery.
* ``loco/<run>/alive/*``: liveliness; a collector whose token disappears without a stop event is
  marked ``lost`` (with the last ``seq`` seen).

Every payload is validated with :func:`schemas.decode` (events: :func:`schemas.decode_event`) and its
header checked against the key it came on, against the run's layout (pinned by the first typed start
event, or the first batch before any: obs width, reward terms; a collector whose start event
disagrees has all its batches quarantined), and its seq against ``--seq-window`` beyond the highest
seen or announced; a payload over ``--max-payload-mb`` is hashed in Zenoh's callback and quarantined
by reference (size, key, sha256), never copied. Bad ones are counted, reported on stderr (rate-limited)
and written unchanged to the quarantine channel; the recorder keeps going. Good ones are written as
they came (no re-encoding) through :class:`pipeline.archive.writer.SegmentWriter` on a thread of its
own (compression, CRC and file writes overlap with receiving and validating), chunks flushed at least
every ``--flush-s``, segments rotated by size and age. Zenoh's callback threads only copy the payload
into a bounded queue; the loop that drains it never calls into Zenoh (replay queries go out from a
helper thread), so back-pressure can never close a cycle through Zenoh's threads.

Accounting per collector (``runs/<run>/manifest.json``, a :class:`schemas.RunManifest` rewritten
atomically every ``--manifest-s`` and on exit): batches ``received`` and ``recovered`` (Zenoh does not
say which samples came from a cache, so a batch counts as recovered when it came through the replay
queryable, fills a gap below the highest ``seq`` already seen, or was created before this recorder
subscribed, i.e. it came from the collector's cache as history), ``duplicates`` dropped, ``missing`` /
``gaps`` in ``0..last_seq``, ``quarantined`` payloads, ``transitions`` (rows), ``lost`` and ``stopped``.

One writer: the recorder holds ``RUN/.lock`` (:mod:`pipeline.runlock`, ``flock``) from before its
first write to its exit; a second recorder (or ``loco ingest`` / ``reindex``) on the folder is refused
with one line naming the holder, exit 2. The manifest is derived data: an unreadable one is rebuilt
from the segments (one stderr line), ``loco reindex`` does the same offline.

Restart: a recorder started on a run directory that already holds segments reads them first (finished
or not; an unfinished one is read up to its last complete chunk) to rebuild the accounting (a known
collector counts as lost until its liveliness token appears, so a recorder started after the
collectors left ends after ``--lost-grace-s`` and names them in the manifest), then opens the next
segment; history from the collectors' caches (and their replay queryables) fills what
the killed recorder missed, within the caches' depth (``loco collect --cache-depth``, 256 batches).

It stops on SIGINT / SIGTERM, after ``--seconds``, or with ``--until-collectors-stop N`` once N
collectors have sent stop (or have been lost for ``--lost-grace-s``) and no stopped collector has
missing batches (waiting at most ``--stop-grace-s`` for late ones); and after a write error (disk
full: exit code 1, ``"exit": "write_error"``). The last stdout line is a JSON summary.

Confirmation: to a collector that sent stop and whose batches ``0..last_seq`` are all here, the recorder
puts ``loco/<run>/ack/<collector>`` (every 0.5 s while its token is up). A stopped collector keeps its
session, cache and replay queryable up until it gets one (at most ``loco collect --linger-s``), so gaps
that are still open at the stop (a link cut near the end) can be filled; with
``--until-collectors-stop`` the recorder, once done, waits up to ``--ack-wait-s`` for the confirmed
collectors to leave.

Example::

    loco record --run-id demo --out runs --until-collectors-stop 3

The package is cut by job, as rosbag2's recorder is: :mod:`.config` (the flags),
:mod:`.transport` (the Zenoh subscriptions and the thread that sends replay queries and acks),
:mod:`.accounting` (per-collector sequence sets and counts), :mod:`.stage` (the bounded hand-overs:
Zenoh's callbacks to the loop, the loop to the MCAP writer thread) and :mod:`.recorder` (validation,
the loop, the manifest and the stop condition).
"""

from pipeline.record.accounting import CollectorState, SeqSet, peek_batch
from pipeline.record.config import RecordConfig
from pipeline.record.recorder import Recorder, main

__all__ = ["CollectorState", "RecordConfig", "Recorder", "SeqSet", "main", "peek_batch"]
