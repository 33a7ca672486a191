"""Checkpoint store: ``checkpoints/<variant>/<version>/`` on disk, and over Zenoh.

On disk (DESIGN.md)::

    checkpoints/<variant>/<version>/weights.pt      torch.save({"state_dict", "config"}) - loads with
                                                    torch.load(weights_only=True)
    checkpoints/<variant>/<version>/manifest.json   schemas.manifest.CheckpointManifest (sha256 of weights)
    checkpoints/<variant>/<version>/metrics.csv     training curve (optional)
    checkpoints/<variant>/latest                    text file holding the newest version number

A version directory is written under a temporary name and renamed into place, and ``latest`` is
replaced atomically, so readers never see half a checkpoint.

Over Zenoh, ``loco serve-checkpoints`` declares a queryable on ``loco/ckpt/**`` and answers
``loco/ckpt/<variant>/<version>`` and ``loco/ckpt/<variant>/latest`` (wildcards answer every
match) with one reply whose payload is an *envelope* (never pickle over the network)::

    b"LOCOCKP1" | u64 big-endian manifest length | manifest JSON (utf-8) | raw weights.pt bytes

:func:`fetch_checkpoint` verifies the weights against the manifest's sha256 before writing them to
a local cache directory.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import os
import shutil
import struct
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import torch
import tyro
from torch import nn
from tyro.conf import Positional

from pipeline.bus import BusConfig, ckpt_key, open_session
from pipeline.cliutil import entry_point, parse
from pipeline.errors import UserError
from pipeline.provenance import git_rev, package_path, sha256_bytes, sha256_file
from schemas.manifest import CheckpointManifest

WEIGHTS_FILE = "weights.pt"
MANIFEST_FILE = "manifest.json"
LATEST_FILE = "latest"
MAGIC = b"LOCOCKP1"
_HEADER = struct.Struct(">Q")
MAX_MANIFEST_BYTES = 1 << 24


class CheckpointError(UserError):
    """A checkpoint that cannot be trusted or found (sha mismatch, missing files, bad envelope)."""


# ----------------------------------------------------------------------------- writing


def versions(root: Path, variant: str) -> list[int]:
    """Existing versions of ``variant`` under ``root``, ascending."""
    d = Path(root) / variant
    if not d.is_dir():
        return []
    return sorted(int(p.name) for p in d.iterdir() if p.is_dir() and p.name.isdigit())


def _atomic_write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(tmp, 0o644)  # mkstemp makes it private; checkpoints are ordinary files
    os.replace(tmp, path)


def encode_weights(state_dict: dict[str, torch.Tensor], variant: str, model_cfg: dict[str, Any]) -> bytes:
    """``weights.pt`` bytes: ``torch.save({"state_dict", "config": {"variant", "model_cfg"}})`` of CPU tensors."""
    state = {k: v.detach().cpu().clone() for k, v in state_dict.items()}
    buf = io.BytesIO()
    torch.save({"state_dict": state, "config": {"variant": variant, "model_cfg": model_cfg}}, buf)
    return buf.getvalue()


def write_version(
    root: Path,
    manifest: CheckpointManifest,
    weights: bytes,
    *,
    extra_files: dict[str, bytes] | None = None,
    forced: bool = False,
    point_latest: bool = True,
) -> Path:
    """Write ``<root>/<variant>/<version>/`` (temp dir + rename) and, by default, point ``latest`` at the newest.

    Args:
        manifest: its ``sha256`` must be that of ``weights`` (checked).
        forced: the manifest's version must be used as is (error if taken); else the next free one.
        point_latest: rewrite ``latest`` (False: leave it, e.g. for a ``best`` snapshot).

    Returns:
        the version directory.
    """
    if sha256_bytes(weights) != manifest.sha256:
        raise CheckpointError(f"{manifest.variant}/{manifest.version}: manifest sha256 is not that of the weights")
    root = Path(root)
    variant, version = manifest.variant, manifest.version
    (root / variant).mkdir(parents=True, exist_ok=True)
    _refuse_old_layout(root / variant)
    tmp = Path(tempfile.mkdtemp(dir=root / variant, prefix=f".v{version}-"))
    tmp.chmod(0o755)  # mkdtemp makes it private; a checkpoint is an ordinary directory
    (tmp / manifest.weights_file).write_bytes(weights)
    (tmp / MANIFEST_FILE).write_text(manifest.to_json())
    for name, data in (extra_files or {}).items():
        (tmp / name).write_bytes(data)
    while True:  # another writer may take the same number: never overwrite, take the next one
        final = root / variant / str(version)
        try:
            os.rename(tmp, final)  # fails if ``final`` exists and is not empty
            break
        except OSError:
            if not final.exists() or forced:
                shutil.rmtree(tmp, ignore_errors=True)
                raise CheckpointError(f"cannot write checkpoint {final}") from None
            version += 1
            manifest = dataclasses.replace(manifest, version=version)
            (tmp / MANIFEST_FILE).write_text(manifest.to_json())
    if point_latest:
        _atomic_write(root / variant / LATEST_FILE, f"{max(versions(root, variant))}\n".encode())
    return final


def write_tag(root: Path, variant: str, tag: str, version: int) -> None:
    """Point the text file ``<root>/<variant>/<tag>`` (``latest``, ``best``) at ``version``, atomically."""
    if not (Path(root) / variant / str(version) / MANIFEST_FILE).is_file():
        raise CheckpointError(f"no checkpoint {variant}/{version} under {root} to tag {tag!r}")
    _atomic_write(Path(root) / variant / tag, f"{int(version)}\n".encode())


def update_metrics(path_or_dir: Path, metrics: dict[str, float]) -> CheckpointManifest:
    """Merge ``metrics`` into a checkpoint's manifest (the weights and their sha256 are unchanged)."""
    d = resolve_dir(path_or_dir)
    manifest = CheckpointManifest.from_json((d / MANIFEST_FILE).read_text())
    new = dataclasses.replace(manifest, metrics={**manifest.metrics, **{k: float(v) for k, v in metrics.items()}})
    _atomic_write(d / MANIFEST_FILE, new.to_json().encode())
    return new


def save_checkpoint(
    root: Path,
    variant: str,
    module: nn.Module,
    model_cfg: dict[str, Any],
    *,
    train_config: dict[str, Any] | None = None,
    data_hash: str = "unknown",
    samples: int = 0,
    wall_time_s: float = 0.0,
    metrics: dict[str, float] | None = None,
    extra_files: dict[str, bytes] | None = None,
    version: int | None = None,
    revision: str | None = None,
    point_latest: bool = True,
) -> Path:
    """Write a new checkpoint version and point ``latest`` at it.

    Args:
        root: checkpoint root (``checkpoints``).
        variant: ``bnn``, ``lnn_fd``, ..., ``estimator``, ``actuator``, ``dreamer``, ``expert``.
        module: the trained module; its ``state_dict`` (CPU tensors) is saved.
        model_cfg: the config dict that rebuilds the module (``learners.registry.build``).
        train_config: recorded in the manifest's ``config`` (with ``model_cfg``).
        data_hash, samples, wall_time_s, metrics: manifest fields (non-finite metrics dropped).
        extra_files: more files for the version directory (e.g. ``metrics.csv``).
        version: force a version number (default: newest + 1).
        revision: git revision to record (default: this checkout's).
        point_latest: move ``latest`` to the newest version (False: leave it).

    Returns:
        the version directory.
    """
    import math

    root = Path(root)
    forced = version is not None
    version = (max(versions(root, variant), default=-1) + 1) if version is None else version
    weights = encode_weights(module.state_dict(), variant, model_cfg)
    manifest = CheckpointManifest(
        variant=variant,
        version=version,
        created_unix_ns=time.time_ns(),
        git_rev=git_rev() if revision is None else revision,
        config={"model_cfg": model_cfg, **(train_config or {})},
        data_hash=data_hash or "unknown",
        samples=int(samples),
        wall_time_s=float(wall_time_s),
        metrics={k: float(v) for k, v in (metrics or {}).items() if isinstance(v, int | float) and math.isfinite(v)},
        weights_file=WEIGHTS_FILE,
        sha256=sha256_bytes(weights),
    )
    return write_version(root, manifest, weights, extra_files=extra_files, forced=forced, point_latest=point_latest)


# ----------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class Checkpoint:
    """A verified checkpoint read from disk.

    Attributes:
        path: version directory.
        manifest: its :class:`CheckpointManifest`.
        state_dict: name -> tensor.
        config: ``{"variant": ..., "model_cfg": {...}}`` stored with the weights.
    """

    path: Path
    manifest: CheckpointManifest
    state_dict: dict[str, torch.Tensor] = field(repr=False)
    config: dict[str, Any]

    @property
    def variant(self) -> str:
        return self.manifest.variant

    def build(self) -> nn.Module:
        """The module, rebuilt from its config with the weights loaded, in eval mode."""
        from learners.registry import build

        module = build(self.config["variant"], self.config.get("model_cfg"))
        module.load_state_dict(self.state_dict)
        return module.eval()


OLD_EXPERT_WEIGHTS = "actor.pt"
"""Weights file of the pre-store PPO expert layout (``<dir>/latest/{actor.pt,manifest.json}``)."""


def old_layout_message(path: Path) -> str:
    """The one-line error for a checkpoint in the old PPO expert layout, with the command that converts it."""
    p = Path(path)
    root = p.parent.parent if p.name in (LATEST_FILE, "best") else p.parent
    return (f"{p} is an old-layout PPO expert checkpoint (actor.pt); convert it to the store with "
            f"`loco convert-expert {p} --out {root}` (or `python -m learners.ppo.checkpoint {p} --out {root}`)")


def _refuse_old_layout(p: Path) -> None:
    if (p / OLD_EXPERT_WEIGHTS).is_file() or (p / LATEST_FILE).is_dir():
        raise CheckpointError(old_layout_message(p))


def resolve_dir(path_or_dir: Path, version: int | str | None = None) -> Path:
    """``checkpoints/<variant>`` (-> its ``latest``, or ``version``: a number or a tag file such as
    ``best``), a version dir, or a weights file -> the version directory.

    Raises:
        FileNotFoundError: nothing there; CheckpointError: the old PPO expert layout (with the
        command that converts it).
    """
    p = Path(path_or_dir)
    if p.is_file():
        p = p.parent
    if not p.exists():
        raise FileNotFoundError(f"no checkpoint at {p}")
    _refuse_old_layout(p)
    if (p / MANIFEST_FILE).is_file():
        return p
    tag = LATEST_FILE if version is None else str(version)
    if not tag.isdigit():
        tag_file = p / tag
        if tag_file.is_file():
            d = p / tag_file.read_text().strip()
            if (d / MANIFEST_FILE).is_file():
                return d
        if tag != LATEST_FILE:
            raise FileNotFoundError(f"no checkpoint tagged {tag!r} under {p}")
        vs = versions(p.parent, p.name)
        if not vs:
            raise FileNotFoundError(f"no checkpoint versions under {p}")
        return p / str(vs[-1])
    d = p / tag
    if not (d / MANIFEST_FILE).is_file():
        raise FileNotFoundError(f"no checkpoint version {version} under {p}")
    return d


def shipped_root() -> Path:
    """The checkpoint root shipped inside the package (``learners/ppo/data``: the trained PPO expert).

    Found with :mod:`importlib.resources`, so it works from a checkout and from an installed wheel.
    """
    return package_path("learners.ppo", "data")


def locate(variant: str, roots: Sequence[Path] = (), version: int | str | None = None,
           shipped: bool = True) -> Path | None:
    """The version directory of ``variant`` in the first root that has it, then the shipped root.

    This is the one search path every command uses (``plan``, ``launch``, ``collect``,
    ``eval-expert``, ``serve-checkpoints``): an explicit root wins; a variant no root holds comes
    from the package's shipped checkpoints when ``shipped``. None when no root has it.
    """
    search = [Path(r) for r in roots] + ([shipped_root()] if shipped else [])
    for root in search:
        if (root / variant).exists():
            return resolve_dir(root / variant, version)
    return None


def read_manifest(path_or_dir: Path) -> CheckpointManifest:
    """The manifest of a checkpoint (no weights read)."""
    d = resolve_dir(path_or_dir)
    return CheckpointManifest.from_json((d / MANIFEST_FILE).read_text())


def decode_weights(data: bytes) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """``weights.pt`` bytes -> (state_dict, config) with ``torch.load(weights_only=True)``."""
    obj = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    if not isinstance(obj, dict) or "state_dict" not in obj:
        raise CheckpointError("weights file does not hold a {'state_dict', 'config'} dict")
    return obj["state_dict"], dict(obj.get("config") or {})


def load_checkpoint(path_or_dir: Path, expected_sha: str | None = None, version: int | str | None = None) -> Checkpoint:
    """Read and verify a checkpoint.

    Args:
        path_or_dir: ``checkpoints/<variant>`` (latest), ``checkpoints/<variant>/<version>``, or the
            weights file.
        expected_sha: if given, the weights' sha256 must equal it (as well as the manifest's).
        version: with a variant directory, pick this version instead of latest.

    Raises:
        CheckpointError: the weights do not match the manifest's (or ``expected_sha``'s) sha256.
        FileNotFoundError: nothing there.
    """
    d = resolve_dir(path_or_dir, version)
    manifest = CheckpointManifest.from_json((d / MANIFEST_FILE).read_text())
    data = (d / manifest.weights_file).read_bytes()
    got = sha256_bytes(data)
    if got != manifest.sha256:
        raise CheckpointError(f"{d / manifest.weights_file}: sha256 {got[:12]}... does not match the manifest's "
                              f"{manifest.sha256[:12]}...; refusing to load")
    if expected_sha is not None and got != expected_sha:
        raise CheckpointError(f"{d / manifest.weights_file}: sha256 {got[:12]}... is not the expected "
                              f"{expected_sha[:12]}...; refusing to load")
    state_dict, config = decode_weights(data)
    return Checkpoint(d, manifest, state_dict, config)


def load_model(path_or_dir: Path, expected_sha: str | None = None) -> nn.Module:
    """Shortcut: :func:`load_checkpoint` + :meth:`Checkpoint.build`."""
    return load_checkpoint(path_or_dir, expected_sha).build()


# ----------------------------------------------------------------------------- envelope


def encode_envelope(manifest_json: str | bytes, weights: bytes) -> bytes:
    """``MAGIC | u64 len | manifest | weights``."""
    m = manifest_json.encode() if isinstance(manifest_json, str) else manifest_json
    return MAGIC + _HEADER.pack(len(m)) + m + weights


def decode_envelope(payload: bytes) -> tuple[CheckpointManifest, bytes]:
    """Inverse of :func:`encode_envelope`; verifies the weights' sha256 against the manifest.

    Raises:
        CheckpointError: bad magic, truncated envelope, invalid manifest or sha mismatch.
    """
    head = len(MAGIC) + _HEADER.size
    if len(payload) < head or payload[: len(MAGIC)] != MAGIC:
        raise CheckpointError("not a checkpoint envelope (bad magic)")
    (n,) = _HEADER.unpack_from(payload, len(MAGIC))
    if n > MAX_MANIFEST_BYTES or head + n > len(payload):
        raise CheckpointError("truncated checkpoint envelope")
    try:
        manifest = CheckpointManifest.from_json(payload[head : head + n])
    except Exception as err:
        raise CheckpointError(f"bad manifest in envelope: {err}") from None
    weights = payload[head + n :]
    got = sha256_bytes(weights)
    if got != manifest.sha256:
        raise CheckpointError(f"checkpoint {manifest.variant}/{manifest.version}: weights sha256 {got[:12]}... "
                              f"does not match the manifest's {manifest.sha256[:12]}...; refused")
    return manifest, weights


# ----------------------------------------------------------------------------- serving


def _parse_key(key: str) -> tuple[str, str] | None:
    parts = str(key).split("/")
    if len(parts) != 4 or parts[:2] != ["loco", "ckpt"]:
        return None
    return parts[2], parts[3]


class CheckpointServer:
    """A Zenoh queryable on ``loco/ckpt/**`` serving the checkpoints under ``root``, and the shipped
    ones (:func:`shipped_root`, the expert) for variants ``root`` does not hold: the search path of
    :func:`locate`, so a remote reader finds the expert the same way as a local one.

    Every reply's weights are re-hashed against the manifest before they go out; a checkpoint that
    fails its sha is answered with ``reply_err`` instead.
    """

    def __init__(self, session: Any, root: Path) -> None:
        self.root = Path(root)
        self.session = session
        self.served = 0
        self._lock = threading.Lock()
        self.queryable = session.declare_queryable("loco/ckpt/**", self._on_query)

    def _candidates(self) -> list[tuple[str, str, Path]]:
        out: list[tuple[str, str, Path]] = []
        seen: set[str] = set()
        roots = [r for r in (self.root, shipped_root()) if r.is_dir()]
        for root in roots:
            vdirs = sorted(p for p in root.iterdir()
                           if p.is_dir() and not p.name.startswith(".") and p.name not in seen)
            seen.update(p.name for p in vdirs)
            out += self._variant_candidates(root, vdirs)
        return out

    @staticmethod
    def _variant_candidates(root: Path, vdirs: list[Path]) -> list[tuple[str, str, Path]]:
        out: list[tuple[str, str, Path]] = []
        for vdir in vdirs:
            vs = versions(root, vdir.name)
            for v in vs:
                out.append((vdir.name, str(v), vdir / str(v)))
            if vs:
                with contextlib.suppress(FileNotFoundError, CheckpointError):
                    out.append((vdir.name, "latest", resolve_dir(vdir)))
        return out

    def _on_query(self, query: Any) -> None:
        import zenoh

        asked = zenoh.KeyExpr(str(query.key_expr))
        for variant, version, d in self._candidates():
            try:
                key = zenoh.KeyExpr(ckpt_key(variant, int(version) if version.isdigit() else version))
            except UserError:
                continue
            if not asked.intersects(key):
                continue
            try:
                manifest_text = (d / MANIFEST_FILE).read_bytes()
                manifest = CheckpointManifest.from_json(manifest_text)
                weights = (d / manifest.weights_file).read_bytes()
                if sha256_bytes(weights) != manifest.sha256:
                    query.reply_err(f"{variant}/{version}: weights do not match their manifest sha256")
                    continue
                query.reply(key, encode_envelope(manifest_text, weights))
                with self._lock:
                    self.served += 1
            except Exception as err:  # one bad checkpoint must not kill the service
                query.reply_err(f"{variant}/{version}: {type(err).__name__}: {err}")

    def close(self) -> None:
        self.queryable.undeclare()


def fetch_checkpoint(session: Any, variant: str, version: int | str = "latest", timeout: float = 10.0,
                     cache_dir: Path = Path(".cache/checkpoints")) -> Path:
    """Get one checkpoint over Zenoh, verify it, and write it under ``cache_dir``.

    Args:
        session: an open ``zenoh.Session``.
        variant: checkpoint variant.
        version: int or ``"latest"``.
        timeout: seconds to wait for replies.
        cache_dir: where ``<variant>/<version>/{manifest.json, weights.pt}`` is written.

    Returns:
        the cached version directory (load it with :func:`load_checkpoint`).

    Raises:
        CheckpointError: no reply, an error reply, or weights failing the sha256 check.
    """
    key = ckpt_key(variant, version)
    errors: list[str] = []
    for reply in session.get(key, timeout=timeout):
        if reply.ok is None:
            errors.append(reply.err.payload.to_bytes().decode("utf-8", "replace"))
            continue
        manifest, weights = decode_envelope(reply.ok.payload.to_bytes())
        if manifest.variant != variant or (version != "latest" and int(version) != manifest.version):
            errors.append(f"reply for {manifest.variant}/{manifest.version} to a query for {key}")
            continue
        d = Path(cache_dir) / manifest.variant / str(manifest.version)
        d.mkdir(parents=True, exist_ok=True)
        _atomic_write(d / manifest.weights_file, weights)
        _atomic_write(d / MANIFEST_FILE, manifest.to_json().encode())
        return d
    detail = "; ".join(errors) if errors else f"no reply within {timeout} s"
    raise CheckpointError(f"cannot fetch {key}: {detail}")


@dataclass(frozen=True)
class ServeConfig:
    """``loco serve-checkpoints [RUN]``: answer ``loco/ckpt/<variant>/<version|latest>`` queries."""

    run: Annotated[Positional[Path | None], tyro.conf.arg(metavar="RUN")] = None
    """The run folder whose ``checkpoints/`` to serve."""
    checkpoints: Path | None = None
    """Checkpoint root to serve (default ``<run>/checkpoints``, else ``checkpoints``)."""
    bus: Annotated[BusConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=BusConfig)
    """Zenoh session options."""
    duration_s: float | None = None
    """Stop after this many seconds (default: run until interrupted)."""


@entry_point("loco serve-checkpoints")
def serve_main(argv: list[str]) -> int:
    """Serve checkpoints over a Zenoh queryable until interrupted."""
    from pipeline.runfolder import rewrite_deprecated, sub

    argv = rewrite_deprecated(argv, "loco serve-checkpoints", renames={"--root": "--checkpoints"})
    cfg = parse(ServeConfig, argv, "loco serve-checkpoints")
    root = cfg.checkpoints or (sub(cfg.run, "checkpoints") if cfg.run is not None else Path("checkpoints"))
    if not root.is_dir():
        raise FileNotFoundError(f"no checkpoint root at {root}")
    session = open_session(cfg.bus)
    server = CheckpointServer(session, root)
    print(f"loco serve-checkpoints: serving {root} (and the shipped {shipped_root()}) on loco/ckpt/** "
          "(Ctrl-C to stop)", file=sys.stderr, flush=True)
    start = time.monotonic()
    try:
        while cfg.duration_s is None or time.monotonic() - start < cfg.duration_s:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
        session.close()
    return 0


__all__ = [
    "Checkpoint",
    "CheckpointError",
    "CheckpointServer",
    "ServeConfig",
    "decode_envelope",
    "encode_envelope",
    "encode_weights",
    "fetch_checkpoint",
    "load_checkpoint",
    "load_model",
    "locate",
    "old_layout_message",
    "read_manifest",
    "resolve_dir",
    "save_checkpoint",
    "serve_main",
    "sha256_file",
    "shipped_root",
    "update_metrics",
    "versions",
    "write_tag",
    "write_version",
]
