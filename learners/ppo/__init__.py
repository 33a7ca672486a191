"""PPO expert: an asymmetric actor-critic trained with TorchRL (optionally a residual over the scripted trot).

Modules: :mod:`.config` (frozen dataclass configs), :mod:`.networks` (running normaliser, actor,
critic, residual base), :mod:`.checkpoint` (weights + manifest I/O), :mod:`.policy` (numpy loader
used by collectors and the planner), :mod:`.train` (``loco train-expert``), :mod:`.evaluate`
(``loco eval-expert``), :mod:`.bench` (``loco bench ppo``).
"""
