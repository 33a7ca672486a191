"""Every ``loco`` subcommand under bad input, through the real CLI (``python -m pipeline.cli``).

One table: a read-only directory (a read-only tmpfs), a full disk (a 64 KiB tmpfs), a file where a
directory is expected and the reverse, an empty and a random ``.mcap``, a random-bytes run directory,
zero and negative sizes, an unknown flag, a closed stdout. Each case checks the exit code, exactly
one stderr line, no traceback, and that nothing complete-looking was left where the output would go.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from pipeline.cli import COMMANDS
from tests.pipeline.go1_archive import write_go1_run
from tests.pipeline.test_recorder_harness import REPO


def _mount(path: Path, options: str) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True,
                          timeout=10)
    return done.returncode == 0


@pytest.fixture(scope="module")
def place(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Path]]:
    """Paths the cases name: a real run, junk files, a read-only and a full directory."""
    root = tmp_path_factory.mktemp("bad")
    good = root / "good"
    write_go1_run(good, run_id="good", batches=4, steps=25)
    (root / "empty.mcap").write_bytes(b"")
    (root / "random.mcap").write_bytes(os.urandom(4096))
    junk = root / "junk"
    junk.mkdir()
    (junk / "junk-0000.mcap").write_bytes(os.urandom(8192))
    (junk / "manifest.json").write_bytes(os.urandom(200))
    (root / "afile").write_text("not a directory\n")
    (root / "adir").mkdir()
    mounted = []
    ro, full = root / "ro", root / "full"
    if _mount(ro, "ro,size=1m"):
        mounted.append(ro)
    if _mount(full, "size=64k"):
        mounted.append(full)
    paths = {"root": root, "good": good, "seg": next(good.glob("*.mcap")), "ro": ro, "full": full}
    try:
        yield paths
    finally:
        for path in mounted:
            subprocess.run(["umount", "-l", str(path)], capture_output=True, timeout=10)


def _run(args: list[str], timeout: float = 120) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", "pipeline.cli", *args], capture_output=True, text=True,
                          timeout=timeout, env=env, cwd=REPO)


UNKNOWN_FLAG = [pytest.param(name, id=f"{name}-unknown-flag") for name in COMMANDS]


@pytest.mark.parametrize("name", UNKNOWN_FLAG)
def test_unknown_flag_is_one_line_naming_it(name: str) -> None:
    required = {"bench": ["sim"], "info": ["x"], "recover": ["x"], "export": ["x"], "report": ["x"], "view": ["x"],
                "ingest": ["x", "--run", "x"], "learn": ["x"], "eval-dynamics": ["x"], "replay": ["x"],
                "convert-expert": ["x"], "reindex": ["x"],
                "survival-vs-error": ["--push", "0=x", "--kstep", "x", "--out", "x"]}
    args = [name, *required.get(name, []), "--no-such-flag", "1"]
    done = _run(args)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2, done.stderr
    assert len(lines) == 1 and "--no-such-flag" in lines[0] and "Traceback" not in done.stderr, done.stderr


# (id, argv with {placeholders}, expected exit code, path that must not be left complete-looking or None)
CASES: list[tuple[str, list[str], int, str | None]] = [
    # zero / negative sizes
    ("sim-envs-0", ["sim", "--envs", "0"], 2, None),
    ("bench-sim-envs-0", ["bench", "sim", "--envs", "0"], 2, None),
    ("collect-transitions-0", ["collect", "--transitions", "0"], 2, None),
    ("collect-batch-negative", ["collect", "--batch", "-3"], 2, None),
    ("record-queue-size-0", ["record", "--queue-size", "0", "--out", "{root}/rec0"], 2, "{root}/rec0"),
    ("record-seq-window-0", ["record", "--seq-window", "0", "--out", "{root}/rec1"], 2, "{root}/rec1"),
    ("launch-collectors-0", ["launch", "--collectors", "0", "--out", "{root}/l0"], 2, "{root}/l0"),
    ("launch-transitions-0", ["launch", "--transitions", "0", "--out", "{root}/l1"], 2, "{root}/l1"),
    ("launch-envs-negative", ["launch", "--envs", "-1", "--out", "{root}/l2"], 2, "{root}/l2"),
    ("recover-chunk-size-0", ["recover", "{seg}", "-o", "{root}/r0.mcap", "--chunk-size", "0"], 2, "{root}/r0.mcap"),
    ("export-bucket-0", ["export", "{good}", "--out", "{root}/e0", "--episode-bucket-size", "0"], 2, "{root}/e0"),
    ("train-expert-envs-0", ["train-expert", "--envs", "0"], 2, None),
    ("eval-expert-episodes-0", ["eval-expert", "--episodes", "0"], 2, None),
    ("learn-steps-0", ["learn", "{good}", "--variant", "bnn", "--steps", "0",
                       "--checkpoints", "{root}/ck0"], 2, "{root}/ck0"),
    ("learn-batch-size-negative", ["learn", "{good}", "--variant", "bnn", "--batch-size", "-1",
                                   "--checkpoints", "{root}/ck1"], 2, "{root}/ck1"),
    ("learn-value-fall-cost-negative", ["learn", "{good}", "--variant", "dreamer", "--value-fall-cost", "-1",
                                        "--checkpoints", "{root}/ck2"], 2, "{root}/ck2"),
    ("eval-dynamics-max-transitions-0", ["eval-dynamics", "{good}", "--max-transitions", "0"], 2, None),
    ("plan-seconds-0", ["plan", "--variant", "oracle", "--seconds", "0"], 2, None),
    ("view-max-episodes-negative", ["view", "{good}", "--max-episodes", "-1", "--save", "{root}/v0.rrd"], 2,
     "{root}/v0.rrd"),
    ("demo-collectors-0", ["demo", "--collectors", "0", "--out", "{root}/d0"], 2, "{root}/d0"),
    # bad values
    ("collect-envs-not-int", ["collect", "--envs", "x"], 2, None),
    ("record-bad-choice", ["record", "--compression", "foo"], 2, None),
    # empty / random .mcap, random-bytes run, missing path
    ("info-empty-mcap", ["info", "{root}/empty.mcap"], 1, None),
    ("info-random-mcap", ["info", "{root}/random.mcap"], 1, None),
    # the manifest is derived data: a junk one is replaced by the segments (a warning), which are damaged,
    # so the run reads like a damaged file (exit 1, as info-random-mcap)
    ("info-junk-run", ["info", "{root}/junk"], 1, None),
    ("info-missing", ["info", "{root}/nope"], 2, None),
    ("recover-empty-mcap", ["recover", "{root}/empty.mcap", "-o", "{root}/r1.mcap"], 2, "{root}/r1.mcap"),
    ("recover-random-mcap", ["recover", "{root}/random.mcap", "-o", "{root}/r2.mcap"], 2, "{root}/r2.mcap"),
    ("export-random-mcap", ["export", "{root}/random.mcap", "--out", "{root}/e1"], 2, "{root}/e1"),
    ("export-junk-run", ["export", "{root}/junk", "--out", "{root}/e2"], 2, "{root}/e2"),
    ("report-junk-run", ["report", "{root}/junk", "--out", "{root}/rep0"], 2, "{root}/rep0"),
    ("report-empty-dir", ["report", "{root}/adir", "--out", "{root}/rep1"], 2, "{root}/rep1"),
    ("view-random-mcap", ["view", "{root}/random.mcap", "--save", "{root}/v1.rrd"], 2, "{root}/v1.rrd"),
    ("view-empty-mcap", ["view", "{root}/empty.mcap", "--save", "{root}/v2.rrd"], 2, "{root}/v2.rrd"),
    ("learn-random-mcap", ["learn", "{root}/random.mcap", "--variant", "bnn", "--steps", "1",
                           "--checkpoints", "{root}/ck2"], 2, "{root}/ck2"),
    ("eval-dynamics-junk-run", ["eval-dynamics", "{root}/junk", "--checkpoints", "{root}/adir"], 2,
     None),
    ("ingest-random-spool", ["ingest", "{root}/random.mcap", "--run", "{good}"], 2, None),
    ("reindex-junk-run", ["reindex", "{root}/junk"], 2, None),
    ("reindex-missing", ["reindex", "{root}/nope"], 2, None),
    ("replay-random-mcap", ["replay", "{root}/random.mcap"], 2, None),
    ("replay-junk-run", ["replay", "{root}/junk"], 2, None),
    # a file where a directory is expected, and the reverse
    ("record-out-is-a-file", ["record", "--out", "{root}/afile"], 2, None),
    ("launch-out-is-a-file", ["launch", "--out", "{root}/afile", "--transitions", "10"], 2, None),
    ("export-out-is-a-file", ["export", "{good}", "--out", "{root}/afile/x"], 2, None),
    ("report-run-is-a-file", ["report", "{root}/afile"], 2, None),
    ("report-out-under-a-file", ["report", "{good}", "--out", "{root}/afile/rep"], 2, None),
    ("recover-input-is-a-dir", ["recover", "{root}/adir", "-o", "{root}/r3.mcap"], 2, "{root}/r3.mcap"),
    ("recover-output-is-a-dir", ["recover", "{seg}", "-o", "{root}/adir"], 2, None),
    ("view-save-is-a-dir", ["view", "{good}", "--save", "{root}/adir"], 2, None),
    ("view-save-under-a-file", ["view", "{good}", "--save", "{root}/afile/v.rrd"], 2, None),
    ("learn-checkpoints-is-a-file", ["learn", "{good}", "--variant", "bnn", "--steps", "1",
                                     "--eval-every", "1", "--checkpoints", "{root}/afile", "--no-progress"], 2, None),
    ("ingest-run-is-a-file", ["ingest", "{seg}", "--run", "{root}/afile"], 2, None),
    # read-only output directory
    ("record-out-read-only", ["record", "--out", "{ro}"], 2, None),
    ("launch-out-read-only", ["launch", "--out", "{ro}", "--transitions", "10"], 2, None),
    ("recover-out-read-only", ["recover", "{seg}", "-o", "{ro}/r.mcap"], 2, "{ro}/r.mcap"),
    ("export-out-read-only", ["export", "{good}", "--out", "{ro}/pq"], 2, "{ro}/pq"),
    ("report-out-read-only", ["report", "{good}", "--out", "{ro}/rep"], 2, "{ro}/rep"),
    ("view-save-read-only", ["view", "{good}", "--save", "{ro}/v.rrd"], 2, "{ro}/v.rrd"),
    ("learn-checkpoints-read-only", ["learn", "{good}", "--variant", "bnn", "--steps", "1",
                                     "--eval-every", "1", "--checkpoints", "{ro}/ck", "--no-progress"], 2, None),
    # full disk
    ("recover-disk-full", ["recover", "{seg}", "-o", "{full}/r.mcap", "--chunk-size", "1000000"], 2, "{full}/r.mcap"),
    ("export-disk-full", ["export", "{good}", "--out", "{full}/pq"], 2, "{full}/pq"),
]


def _fill(text: str, place: dict[str, Path]) -> str:
    return text.format(**{k: str(v) for k, v in place.items()})


def _left_behind(path: Path) -> list[str]:
    """Complete-looking things at ``path`` or beside it (hidden temporary names excluded)."""
    found = [str(path)] if path.exists() else []
    if path.parent.is_dir():
        found += [str(p) for p in path.parent.iterdir() if p.name.startswith(f".{path.name}")]
    return found


@pytest.mark.parametrize(("args", "code", "output"), [pytest.param(a, c, o, id=i) for i, a, c, o in CASES])
def test_bad_input_is_one_line_without_traceback(place: dict[str, Path], args: list[str], code: int,
                                                  output: str | None) -> None:
    for name in ("ro", "full"):
        if any(f"{{{name}}}" in a for a in args) and not os.path.ismount(place[name]):
            pytest.skip("cannot mount a tmpfs here (needs root / CAP_SYS_ADMIN)")
    argv = [_fill(a, place) for a in args]
    done = _run(argv)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == code, (argv, done.returncode, done.stderr[-2000:])
    # one error line; the only other line allowed is the documented warning that an unreadable
    # manifest.json is being replaced by the segments (the manifest is derived data)
    errors = [line for line in lines if not line.startswith("warning: ")]
    warnings = [line for line in lines if line.startswith("warning: ")]
    assert len(errors) == 1, (argv, done.stderr[-2000:])
    assert all("manifest.json is unreadable" in w for w in warnings) and len(warnings) <= 1, (argv, warnings)
    assert "Traceback" not in done.stderr and "terminate called" not in done.stderr
    if output is not None:
        assert _left_behind(Path(_fill(output, place))) == [], argv


def test_closed_stdout_exits_quietly(place: dict[str, Path]) -> None:
    """``loco info ... | head``: the reader went away; no BrokenPipeError traceback, exit 141."""
    for args in (["info", str(place["good"])], ["info", str(place["good"]), "--json"], ["--help"]):
        env = dict(os.environ, PYTHONPATH=str(REPO))
        read, write = os.pipe()
        os.close(read)  # nobody will read: the first write gets EPIPE
        proc = subprocess.run([sys.executable, "-m", "pipeline.cli", *args], stdout=write, stderr=subprocess.PIPE,
                              text=True, timeout=60, env=env, cwd=REPO)
        os.close(write)
        assert proc.returncode == 141, (args, proc.stderr)
        assert proc.stderr == "", (args, proc.stderr)
