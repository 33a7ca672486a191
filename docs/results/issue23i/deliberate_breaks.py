"""Apply one deliberate break at a time, run the tests that should catch it, revert.

Usage, from the repo root: python docs/results/issue23i/deliberate_breaks.py [INDEX ...]
(its output: deliberate_breaks.log)
"""
import os
import subprocess
import sys
from pathlib import Path

W = str(Path(__file__).resolve().parents[3])
T = "tests/pipeline/test_interop.py"
BREAKS = [
    ("wall-clock stamps (old scheme: batch log time + row spacing)", "pipeline/archive/foxglove.py",
     "    times = t0[robot[order]] + steps * dt_ns\n",
     "    times = cols['log_time_ns'][order] + (steps % 25) * dt_ns\n",
     [f"{T}::test_foxglove_log_times_are_sim_time_in_file_order"],
     ("_COLUMNS = (\"env_id\",", "_COLUMNS = (\"log_time_ns\", \"env_id\",")),
    ("JointState field renamed effort->torque", "pipeline/archive/foxglove.py",
     '"velocity": v[j], "effort": e[j]}', '"velocity": v[j], "torque": e[j]}',
     [f"{T}::test_every_foxglove_message_is_a_published_type"], None),
    ("scene: one entity per robot (trunk only)", "pipeline/archive/foxglove.py",
     "        for b, name in enumerate(model.bodies):\n            frame = f\"{collector}/env{env}/{name}\"",
     "        for b, name in enumerate(model.bodies[:1]):\n            frame = f\"{collector}/env{env}/{name}\"",
     [f"{T}::test_scene_has_one_entity_per_robot_body_on_the_link_frames"], None),
    ("link tree: world poses published as parent-relative", "pipeline/archive/foxglove.py",
     "        rel_pos = np.where(has[None, :, None], _qrot(inv, xpos - ppos), xpos)",
     "        rel_pos = xpos",
     [f"{T}::test_foxglove_poses_are_the_recorded_qpos_and_feet_touch_the_ground"], None),
    ("no grid offset", "pipeline/archive/foxglove.py",
     "    return {r: (float((i % cols) * spacing), float((i // cols) * spacing))"
     " for i, r in enumerate(sorted(robots))}",
     "    return {r: (0.0, 0.0) for i, r in enumerate(sorted(robots))}",
     [f"{T}::test_foxglove_poses_are_the_recorded_qpos_and_feet_touch_the_ground"], None),
    ("per-robot files ignore the collector filter", "pipeline/archive/foxglove.py",
     "    cols = run.read_columns(list(_COLUMNS), collectors)", "    cols = run.read_columns(list(_COLUMNS))",
     [f"{T}::test_foxglove_one_file_per_robot", f"{T}::test_export_cli_formats_and_collectors"], None),
    ("lerobot: no split at gaps", "pipeline/archive/lerobot.py",
     "(c[1:] == c[:-1]) & (e[1:] == e[:-1]) & (s[1:] == s[:-1] + 1)]", "(c[1:] == c[:-1]) & (e[1:] == e[:-1])]",
     [f"{T}::test_lerobot_export_splits_episodes_at_lost_batches"], None),
    ("lerobot: dataset_from_index off by one", "pipeline/archive/lerobot.py",
     '"dataset_from_index": index, "dataset_to_index": index + length,',
     '"dataset_from_index": index + 1, "dataset_to_index": index + length,',
     [f"{T}::test_lerobot_export_is_the_v3_layout"], None),
    ("lerobot: no quantiles in stats", "pipeline/archive/lerobot.py",
     "    for q, row in zip(QUANTILES, np.quantile(x, QUANTILES, axis=0)):",
     "    for q, row in zip((), np.quantile(x, QUANTILES, axis=0)):",
     [f"{T}::test_lerobot_export_is_the_v3_layout"], None),
    ("shipped schema copy edited", "pipeline/archive/foxglove_schemas/foxglove.JointStates.json",
     '"effort": {', '"torque": {',
     [f"{T}::test_shipped_schema_copies_are_the_installed_published_ones"], None),
]
only = sys.argv[1:]
for i, (what, path, old, new, tests, extra) in enumerate(BREAKS):
    if only and str(i) not in only:
        continue
    full = Path(W) / path
    src = full.read_text()
    assert old in src, (what, old)
    broken = src.replace(old, new)
    if extra:
        assert extra[0] in broken
        broken = broken.replace(extra[0], extra[1])
    full.write_text(broken)
    try:
        r = subprocess.run([f"{W}/.venv/bin/python", "-m", "pytest", "-q", "-p", "no:cacheprovider", *tests],
                           cwd=W, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": W})
        lines = [ln for ln in r.stdout.splitlines()
                 if ln.startswith(("FAILED", "ERROR")) or " passed" in ln or " failed" in ln]
        print(f"[{i}] {what}: rc={r.returncode}", *lines[-4:], sep="\n    ", flush=True)
    finally:
        full.write_text(src)
