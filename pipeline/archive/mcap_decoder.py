"""An ``mcap`` decoder factory for loco's ``arrow.ipc`` transition messages (and ``json`` events).

With it the ``mcap`` library's own reader decodes a loco recording::

    from mcap.reader import make_reader
    from pipeline.archive.mcap_decoder import DecoderFactory

    with open("runs/r1/r1-0000.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, table in reader.iter_decoded_messages():
            ...   # table: pyarrow.Table of one batch (header in table.schema.metadata), or an event dict

Transition batches are validated like every loco reader does (:func:`schemas.decode`); a message
that fails raises :class:`schemas.SchemaError`.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import mcap.decoder
import pyarrow as pa
from mcap.records import Schema

from pipeline.archive import layout
from schemas import SCHEMA_NAME, decode

__all__ = ["DecoderFactory", "decode_transition"]


def decode_transition(data: bytes) -> pa.Table:
    """One ``arrow.ipc`` message -> a one-batch Arrow table (validated; header in the schema metadata)."""
    _, batch = decode(data)
    return pa.Table.from_batches([batch])


def _decode_json(data: bytes) -> Any:
    return json.loads(data)


class DecoderFactory(mcap.decoder.DecoderFactory):
    """Decodes ``arrow.ipc`` ``loco.TransitionBatch`` messages to Arrow tables and ``json`` events to dicts."""

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Callable[[bytes], Any] | None:
        if message_encoding == layout.TX_ENCODING and (schema is None or schema.name == SCHEMA_NAME):
            return decode_transition
        if message_encoding == layout.EVENT_ENCODING:
            return _decode_json
        return None
