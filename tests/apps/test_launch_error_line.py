"""``loco launch``'s line for a dead child names its last *error* line, never a stack frame
(RELIABILITY.md promise 26): real child processes that log an error and then leave a faulthandler
stack dump (what the launcher's SIGUSR1 before a SIGKILL produces) or die in a traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from apps.launch import Child, last_error_line

ERROR = "loco record: writing stopped: [Errno 28] No space left on device: 'runs/x/x-0003.mcap'"

DUMP = f"""
import faulthandler, os, signal, sys, threading, time
print({ERROR!r}, file=sys.stderr, flush=True)
def after_write_error():  # frames of a dump name functions like this one: a frame is no error line
    time.sleep(30)
threading.Thread(target=after_write_error, daemon=True).start()
time.sleep(0.1)
faulthandler.dump_traceback(all_threads=True)
os.kill(os.getpid(), signal.SIGKILL)
"""

TRACEBACK = """
import faulthandler, os, signal, traceback
def publish_or_fail():
    raise RuntimeError("publishing failed: session closed")
try:
    publish_or_fail()
except RuntimeError:
    traceback.print_exc()
faulthandler.dump_traceback()
os.kill(os.getpid(), signal.SIGKILL)
"""


def _child(tmp_path: Path, code: str) -> tuple[Child, int]:
    err, out = tmp_path / "c.err", tmp_path / "c.out"
    with open(err, "wb") as fe, open(out, "wb") as fo:
        proc = subprocess.Popen([sys.executable, "-c", code], stdout=fo, stderr=fe)
        status = proc.wait(30)
    return Child("c0", proc, out, err, (fo, fe)), status  # type: ignore[arg-type]


@pytest.mark.parametrize(("code", "want"),
                         [(DUMP, ERROR), (TRACEBACK, "RuntimeError: publishing failed: session closed")],
                         ids=["error-then-stack-dump", "traceback-then-stack-dump"])
def test_last_error_line_skips_stack_frames(tmp_path: Path, code: str, want: str) -> None:
    child, status = _child(tmp_path, code)
    log = child.err_path.read_text()
    assert status != 0 and ('File "' in log)  # the log really ends in stack frames
    assert not log.strip().splitlines()[-1].startswith(want[:20])
    line = last_error_line(child)
    assert line == want
    assert 'File "' not in line and "most recent call" not in line


def test_a_log_without_an_error_word_gives_its_last_plain_line(tmp_path: Path) -> None:
    child, _ = _child(tmp_path, "import sys; print('c0: 40 batches', file=sys.stderr); print('bye', file=sys.stderr)")
    assert last_error_line(child) == "bye"
