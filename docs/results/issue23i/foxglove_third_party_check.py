"""Third-party check of a loco Foxglove export, in FILE order (how a player streams it).

Run with the interop venv's Python (the ``mcap`` reader and the ``jsonschema`` validator, no loco code):
every message is validated against its own channel's schema; per channel, log times never go back and
the step between consecutive messages is counted in ms.

    /work/venvs/interop312/bin/python foxglove_third_party_check.py RUN/foxglove/RUN.mcap
"""

import collections
import json
import sys

import jsonschema
from mcap.reader import make_reader


def main(path: str) -> dict:
    """Counts of messages, invalid ones, backward steps and step sizes (ms) per channel."""
    validators: dict[int, jsonschema.Draft202012Validator] = {}
    last: dict[str, int] = {}
    steps: collections.Counter = collections.Counter()
    types: collections.Counter = collections.Counter()
    n = back = bad = 0
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            n += 1
            types[schema.name] += 1
            if schema.id not in validators:
                validators[schema.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
            if not validators[schema.id].is_valid(json.loads(message.data)):
                bad += 1
            prev = last.get(channel.topic)
            if prev is not None:
                back += message.log_time < prev
                steps[(message.log_time - prev) // 1_000_000] += 1
            last[channel.topic] = message.log_time
        metadata = [m.name for m in reader.iter_metadata()]
    return {"messages": n, "channels": len(last), "invalid": bad, "backwards": back,
            "step_ms": dict(steps.most_common(3)), "types": dict(types), "metadata": metadata}


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1])))
