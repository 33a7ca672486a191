"""MCAP archive of a run: write segments, read them back (also unfinished or truncated ones), inspect,
recover, export.

Modules (each has one role):

* :mod:`pipeline.archive.layout`: topics, encodings, schema records, segment file names, the
  quarantine envelope. The one place that fixes how a run looks inside MCAP.
* :mod:`pipeline.archive.mcapio`: low-level, fault-tolerant reading of one segment (indexed through the
  summary when the footer is there, a sequential scan up to the first bad record otherwise).
* :mod:`pipeline.archive.writer`: :class:`~pipeline.archive.writer.SegmentWriter`, used by the recorder.
* :mod:`pipeline.archive.reader`: :func:`~pipeline.archive.reader.open_run` and the learner-facing API.
* :mod:`pipeline.archive.info`, :mod:`~pipeline.archive.recover`, :mod:`~pipeline.archive.export`: the
  ``loco info`` / ``loco recover`` / ``loco export`` commands.
* :mod:`pipeline.archive.bench`: archive halves of ``loco bench pipeline``.
* :mod:`pipeline.archive.synthetic`: valid synthetic transition batches for tests and benchmarks.

Importing this package imports nothing heavy; import the submodules you need.
"""
