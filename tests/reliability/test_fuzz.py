"""Bad input: hypothesis mutates real payloads and real MCAP segments. Decoders raise only
``SchemaError``; the archive readers only ``ArchiveError`` / ``SchemaError``; ``loco info`` and
``loco recover`` return an exit code with at most a one-line error, never a traceback."""

from __future__ import annotations

import contextlib
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.archive import info, recover
from pipeline.archive.errors import ArchiveError
from pipeline.archive.reader import open_run
from pipeline.archive.synthetic import write_synthetic_run
from pipeline.archive.writer import WriterConfig
from schemas import FIELD_NAMES, SchemaError, decode, decode_event
from tests.reliability.zenoh_util import REPO

SLOW = settings(max_examples=1500, deadline=None, suppress_health_check=list(HealthCheck))
FAST = settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))


@pytest.fixture(scope="module")
def real(tmp_path_factory: pytest.TempPathFactory) -> dict:
    root = tmp_path_factory.mktemp("fuzz")
    written, _ = write_synthetic_run(root / "run-1", batches=4,
                                     config=WriterConfig(attach_mjcf=False, chunk_size=8 * 1024), quarantine=1)
    path = written.segments[0].path
    tx = [m.data for _, _, m in open_run(root / "run-1", strict=True).iter_raw(("tx",))]
    ev = [m.data for _, _, m in open_run(root / "run-1", strict=True).iter_raw(("ev",))]
    assert tx and ev
    return {"segment": path.read_bytes(), "tx": [bytes(t) for t in tx], "ev": [bytes(e) for e in ev]}


@st.composite
def mutated(draw: st.DrawFn, data: bytes) -> bytes:
    """Bit flips, byte overwrites, truncation, insertion, deletion of a real payload."""
    buf = bytearray(data)
    for _ in range(draw(st.integers(1, 6))):
        op = draw(st.sampled_from(["flip", "set", "cut", "insert", "delete"]))
        if not buf:
            break
        i = draw(st.integers(0, len(buf) - 1))
        if op == "flip":
            buf[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "set":
            buf[i] = draw(st.sampled_from([0, 0xFF, 0x7F, 0x80, draw(st.integers(0, 255))]))
        elif op == "cut":
            del buf[i:]
        elif op == "insert":
            buf[i:i] = draw(st.binary(min_size=1, max_size=16))
        else:
            del buf[i: i + draw(st.integers(1, 64))]
    return bytes(buf)



@SLOW
@given(st.data())
def test_decode_raises_only_schema_error(real: dict, data: st.DataObject) -> None:
    base = data.draw(st.sampled_from(real["tx"]))
    payload = data.draw(st.one_of(mutated(base), st.binary(max_size=2048)))
    with contextlib.suppress(SchemaError):
        decode(payload)


@SLOW
@given(st.data())
def test_decode_event_raises_only_schema_error(real: dict, data: st.DataObject) -> None:
    base = data.draw(st.sampled_from(real["ev"]))
    payload = data.draw(st.one_of(mutated(base), st.binary(max_size=512), st.text(max_size=200)))
    with contextlib.suppress(SchemaError):
        decode_event(payload)


def _segment_in(tmp: Path, blob: bytes) -> Path:
    run = tmp / "run-1"
    run.mkdir(parents=True, exist_ok=True)
    for old in run.glob("*"):
        old.unlink()
    path = run / "run-1-0000.mcap"
    path.write_bytes(blob)
    return path


@FAST
@given(st.data())
def test_reader_and_cli_on_mutated_segments(real: dict, tmp_path_factory: pytest.TempPathFactory,
                                            data: st.DataObject) -> None:
    import contextlib
    import io

    tmp = tmp_path_factory.mktemp("seg")
    blob = data.draw(mutated(real["segment"]))
    path = _segment_in(tmp, blob)
    for strict in (True, False):
        with contextlib.suppress(ArchiveError, SchemaError):
            open_run(path.parent, strict=strict).read_columns(list(FIELD_NAMES)[:3])
    for run_main, argv, codes in (
        (info.main, [str(path)], (0, 1, 2)),
        (info.main, [str(path), "--json"], (0, 1, 2)),
        (recover.main, [str(path), "-o", str(tmp / "out.mcap"), "--force"], (0, 1, 2)),
    ):
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = run_main(argv)
        lines = err.getvalue().strip().splitlines()
        assert code in codes, (argv, code)
        assert len(lines) <= 1 and "Traceback" not in err.getvalue(), (argv, err.getvalue()[-2000:])


@pytest.mark.timeout(120)
def test_cli_subprocess_never_prints_a_traceback(real: dict, tmp_path: Path) -> None:
    """The same through the real ``loco`` entry point, on a few fixed mutations (process start is slow)."""
    blob = real["segment"]
    cases = [blob[: len(blob) // 2], blob[:100], blob[:-30], blob[:8] + b"\xff" * 64 + blob[72:],
             bytes(b ^ 0x55 if 200 < i < 400 else b for i, b in enumerate(blob))]
    for n, case in enumerate(cases):
        path = _segment_in(tmp_path / str(n), case)
        for args in (["info", str(path)], ["info", str(path.parent), "--json"],
                     ["recover", str(path), "-o", str(tmp_path / f"o{n}.mcap"), "--force"]):
            done = subprocess.run([sys.executable, "-m", "pipeline.cli", *args], capture_output=True, text=True,
                                  timeout=60, cwd=REPO)
            assert done.returncode in (0, 1, 2), (args, done.returncode, done.stderr[-2000:])
            assert "Traceback" not in done.stderr and len(done.stderr.strip().splitlines()) <= 1, (
                args, done.stderr[-2000:])
