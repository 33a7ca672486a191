"""Where the planner's models come from: a local checkpoint root or the Zenoh store.

Both sources give verified checkpoint directories (``learners.store``: the weights' sha256 must
match the manifest; a mismatch raises :class:`learners.store.CheckpointError` and is never loaded).
Components: the dynamics variant, ``actuator``, ``dreamer`` (π_θ, r_θ, V_θ), ``estimator`` and the
PPO ``expert``, every one a store variant found the same way: the source, then the checkpoints
shipped in the package (:func:`learners.store.locate`; today only the expert ships). Missing heads
fall back (PD actuator, tracking reward, zero value, scripted trot, privileged state) and the
record says which; a missing dynamics model is an error unless random weights are allowed (benchmarks).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from torch import nn

from learners.registry import DYNAMICS_VARIANTS as DYNAMICS
from learners.registry import EXPERT, build, default_config
from learners.store import (
    CheckpointError,
    fetch_checkpoint,
    load_checkpoint,
    locate,
    resolve_dir,
    shipped_root,
    versions,
)
from pipeline.errors import UserError


class Source(Protocol):
    """A place to find checkpoint version directories."""

    def resolve(self, name: str, version: str = "latest") -> Path | None:
        """The verified-on-load version directory of ``name``, or None when there is none."""
        ...

    def describe(self) -> str:
        ...


@dataclass
class LocalSource:
    """``<root>/<name>/<version>/`` on disk (``latest``: the ``latest`` file or newest version)."""

    root: Path

    def resolve(self, name: str, version: str = "latest") -> Path | None:
        base = Path(self.root) / name
        if not base.exists():
            return None
        try:
            return resolve_dir(base, None if version == "latest" else version)
        except FileNotFoundError:
            return None

    def latest_version(self, name: str) -> int | None:
        vs = versions(Path(self.root), name)
        return vs[-1] if vs else None

    def describe(self) -> str:
        return f"local:{self.root}"


@dataclass
class ZenohSource:
    """``loco/ckpt/<name>/<version>`` from ``loco serve-checkpoints``, cached under ``cache_dir``."""

    session: Any
    cache_dir: Path = Path(".cache/checkpoints")
    timeout: float = 10.0

    def resolve(self, name: str, version: str = "latest") -> Path | None:
        try:
            return fetch_checkpoint(
                self.session, name, int(version) if version.isdigit() else version, self.timeout, self.cache_dir
            )
        except CheckpointError as err:
            if "no reply" in str(err):
                return None
            raise

    def describe(self) -> str:
        return "zenoh:loco/ckpt"


@dataclass
class Components:
    """The loaded models (``None`` where absent) and where each came from.

    Attributes:
        origin: component -> ``"<variant>/<version> sha256:<12 hex>"``, ``"random"`` or ``"absent"``.
    """

    dynamics: nn.Module | None = None
    actuator: nn.Module | None = None
    dreamer: nn.Module | None = None
    estimator: nn.Module | None = None
    expert: Any = None
    origin: dict[str, str] = field(default_factory=dict)

    @property
    def weights(self) -> str:
        """``"trained"`` when the dynamics model came from a checkpoint, else ``"random"``."""
        return "random" if self.origin.get("dynamics", "random") == "random" else "trained"


def random_dynamics(variant: str) -> nn.Module:
    """An untrained dynamics model shaped as ``loco learn`` trains it (Go1 sizes; benchmarks, tests)."""
    return build(variant, default_config(variant)).eval()


def random_heads() -> dict[str, nn.Module]:
    """Untrained actuator net and dreamer heads (benchmarks only)."""
    from learners.heads import ActuatorNet, DreamerHeads

    return {"actuator": ActuatorNet().eval(), "dreamer": DreamerHeads().eval()}


def resolve(source: Source, name: str, version: str = "latest") -> Path | None:
    """``name`` from ``source``, else from the package's shipped checkpoints; None when neither has it."""
    path = source.resolve(name, version)
    if path is None:
        try:
            path = locate(name, (), None if version == "latest" else version)
        except FileNotFoundError:
            return None
    return path


def _origin(path: Path, manifest: Any) -> str:
    shipped = " (shipped)" if shipped_root() in Path(path).resolve().parents else ""
    return f"{manifest.variant}/{manifest.version} sha256:{manifest.sha256[:12]}{shipped}"


def load_store_module(source: Source, name: str, version: str = "latest") -> tuple[nn.Module, str] | None:
    """Resolve, verify (sha256) and build one ``learners.store`` checkpoint, or None if absent."""
    path = resolve(source, name, version)
    if path is None:
        return None
    ckpt = load_checkpoint(path)
    return ckpt.build(), _origin(path, ckpt.manifest)


def load_expert(source: Source) -> tuple[Any, str] | None:
    """The PPO expert (``learners.ppo.policy.load_actor`` verifies its sha256), or None if absent."""
    path = resolve(source, EXPERT)
    if path is None:
        return None
    from learners.ppo.policy import load_actor

    expert = load_actor(path)
    return expert, _origin(path, expert.manifest)


def load_components(
    variant: str,
    source: Source | None,
    version: str = "latest",
    allow_random: bool = False,
    want_estimator: bool = True,
) -> Components:
    """Load what planning with ``variant`` needs.

    Args:
        variant: a dynamics variant, ``"expert"``, ``"policy"`` (π_θ alone) or ``"oracle"``.
        source: where checkpoints live; None: nothing is loaded (random / fallbacks only).
        version: version of the dynamics checkpoint (heads always use ``latest``).
        allow_random: use untrained models where checkpoints are missing (dynamics, actuator and
            dreamer heads), for benchmarks.
        want_estimator: load the estimator (skipped for ``--privileged``).

    Raises:
        UserError: a needed checkpoint is missing; CheckpointError: one fails its sha256.
    """
    comps = Components()
    loaded: dict[str, tuple[Any, str] | None] = {}
    names: list[str] = []
    if variant in DYNAMICS:
        names += [variant, "actuator", "dreamer"]
    elif variant in ("oracle", "policy"):
        names += ["dreamer"]
    if want_estimator and variant not in ("oracle", "policy"):
        names.append("estimator")
    for name in names:
        wanted = version if name == variant else "latest"
        loaded[name] = None if source is None else load_store_module(source, name, wanted)
    expert = None if source is None else load_expert(source)
    if variant == "policy" and loaded.get("dreamer") is None and not allow_random:
        where = source.describe() if source is not None else "nowhere (no checkpoint source)"
        raise UserError(f"no dreamer checkpoint found in {where}; train one with `loco learn --variant dreamer`")
    if variant == "expert" and expert is None:
        where = source.describe() if source is not None else "nowhere (no checkpoint source)"
        raise UserError(f"no expert checkpoint found in {where}; train one with `loco train-expert`")
    randoms = random_heads() if allow_random else {}
    if variant in DYNAMICS:
        if loaded[variant] is not None:
            comps.dynamics, comps.origin["dynamics"] = loaded[variant]
        elif allow_random:
            comps.dynamics, comps.origin["dynamics"] = random_dynamics(variant), "random"
        else:
            where = source.describe() if source is not None else "nowhere (no checkpoint source)"
            raise UserError(f"no {variant} checkpoint found in {where}; train one with `loco learn` "
                            "(or benchmark untrained models with `loco bench planner`)")
    for name in ("actuator", "dreamer", "estimator"):
        got = loaded.get(name)
        if got is not None:
            setattr(comps, name, got[0])
            comps.origin[name] = got[1]
        elif name in randoms and name in names:
            setattr(comps, name, randoms[name])
            comps.origin[name] = "random"
        elif name in names:
            comps.origin[name] = "absent"
    if expert is not None:
        comps.expert, comps.origin["expert"] = expert
    else:
        comps.origin["expert"] = "absent"
    return comps
