"""Run by the interop venv's Python (LeRobot 0.7.x, Python >= 3.12), never by loco's: load a
``loco export --format lerobot`` folder with LeRobot's own ``LeRobotDataset``, offline, and print one
JSON line of what LeRobot sees. ``tests/pipeline/test_lerobot_real.py`` checks it against the run.

Usage: ``python lerobot_check.py EXPORT_DIR``
"""

from __future__ import annotations

import json
import os
import sys

os.environ["HF_HUB_OFFLINE"] = "1"  # a local dataset: nothing may come from a hub
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")


def main(root: str) -> int:
    import lerobot
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("loco/export", root=root)
    meta = ds.meta
    out: dict = {
        "lerobot": lerobot.__version__ if hasattr(lerobot, "__version__") else "?",
        "codebase_version": meta.info.codebase_version, "fps": ds.fps, "num_episodes": ds.num_episodes,
        "num_frames": ds.num_frames, "len": len(ds), "robot_type": meta.robot_type,
        "shapes": {k: list(v) for k, v in meta.shapes.items()},
        "names": {k: v for k, v in meta.names.items()},
        "episode_lengths": [int(x) for x in meta.episodes["length"]],
        "tasks": [str(t) for t in meta.tasks.index],
        "stats_keys": sorted(meta.stats["action"].keys()) if meta.stats else [],
    }
    item = ds[0]
    out["item0"] = {k: list(v.shape) if isinstance(v, torch.Tensor) else str(type(v).__name__) for k, v in item.items()}
    out["item0_task"] = item.get("task")
    out["item0_qpos"] = item["observation.qpos"].tolist()
    last = ds[len(ds) - 1]
    out["last_index"] = int(last["index"])
    out["last_frame_index"] = int(last["frame_index"])
    out["last_qpos"] = last["observation.qpos"].tolist()

    loader = torch.utils.data.DataLoader(ds, batch_size=8, shuffle=False, num_workers=0)
    batch = next(iter(loader))
    out["batch"] = {k: list(v.shape) for k, v in batch.items() if isinstance(v, torch.Tensor)}
    out["batch_index"] = batch["index"].tolist()

    fps = ds.fps
    deltas = {"observation.qpos": [-2 / fps, -1 / fps, 0.0], "action": [0.0, 1 / fps, 2 / fps, 3 / fps]}
    win = LeRobotDataset("loco/export", root=root, delta_timestamps=deltas)
    ep0 = int(meta.episodes["length"][0])
    probe = [0, 1, ep0 - 1] if ep0 >= 2 else [0]
    out["windows"] = []
    for i in probe:
        w = win[i]
        out["windows"].append({
            "i": i, "qpos_shape": list(w["observation.qpos"].shape), "action_shape": list(w["action"].shape),
            "qpos_pad": w["observation.qpos_is_pad"].tolist(), "action_pad": w["action_is_pad"].tolist(),
            "qpos": w["observation.qpos"].tolist(), "action": w["action"].tolist(),
        })
    wl = torch.utils.data.DataLoader(win, batch_size=4, shuffle=True, num_workers=0,
                                     generator=torch.Generator().manual_seed(0))
    wb = next(iter(wl))
    out["window_batch"] = {k: list(v.shape) for k, v in wb.items() if isinstance(v, torch.Tensor)}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
