"""A real-physics Go1 run for the interop checks: K collectors x E robots of the scripted trot, 20 s
episodes, each collector's `start` event, batches stamped with the wall clock (the sim runs faster than
real time). Usage: python docs/results/issue23i/make_go1_run.py OUT_RUN_DIR [TRANSITIONS]"""
import sys
import time
from pathlib import Path

import numpy as np

from pipeline.archive.writer import SegmentWriter, WriterConfig
from pipeline.sim.config import EnvConfig
from pipeline.sim.env import Go1BatchEnv
from pipeline.sim.policies import ScriptedTrot
from schemas import CURRENT_VERSION, FIELD_NAMES, Event, StartInfo, encode_event
from schemas.transition import BatchHeader, build_batch, encode

out, total = Path(sys.argv[1]), int(sys.argv[2]) if len(sys.argv) > 2 else 8000
collectors, envs, steps = ("c0", "c1"), 4, 50
writer = SegmentWriter(out, out.name, WriterConfig(attach_mjcf=False))
env = Go1BatchEnv(EnvConfig(num_envs=envs, episode_s=20.0, seed=0))
t_wall = time.time()
for k, collector in enumerate(collectors):
    obs = env.reset()
    policy = ScriptedTrot(envs, env.ctrl_dt)
    info = StartInfo(CURRENT_VERSION, env.obs_dim, (), 12, float(env.ctrl_dt), 0.005, tuple(env.reward_terms),
                     "scripted", envs, steps, k, 0.0, 20.0, None, 1, "bench")
    now = time.time_ns()
    writer.write_event(collector, encode_event(Event(out.name, collector, "start", now, info.to_data())), now)
    for seq in range(total // (len(collectors) * envs * steps)):
        outs = []
        for _ in range(steps):
            outs.append(env.step(policy(obs)))
            obs = env.obs
        cols = {n: np.concatenate([getattr(o, n) for o in outs]) for n in FIELD_NAMES if n != "policy_action"}
        cols["policy_action"] = cols["action"]
        now = time.time_ns()
        header = BatchHeader(run_id=out.name, collector_id=collector, seq=seq, obs_dim=env.obs_dim,
                             policy_id="scripted", created_unix_ns=now, reward_terms=env.reward_terms)
        writer.write_batch(collector, seq, encode(build_batch(header, cols)), now, now)
writer.close()
print({"out": str(out), "seconds": round(time.time() - t_wall, 1)})
