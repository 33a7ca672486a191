"""``--device``: checked against what this torch build offers, with a one-line error instead of a traceback."""

from __future__ import annotations

import torch

from pipeline.errors import UserError


def check_device(name: str) -> torch.device:
    """``torch.device(name)`` if this torch can run on it.

    Raises:
        UserError: an unknown device string, or a CUDA/MPS device this build or machine lacks.
    """
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError) as err:
        raise UserError(f"--device {name!r} is not a torch device ({err})") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            build = "a CPU-only build" if torch.version.cuda is None else f"CUDA {torch.version.cuda}, no GPU visible"
            raise UserError(f"--device {name}: torch {torch.__version__} has no usable CUDA ({build}); "
                            "use --device cpu")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise UserError(f"--device {name}: only {torch.cuda.device_count()} CUDA device(s) visible")
    elif device.type == "mps" and not torch.backends.mps.is_available():
        raise UserError(f"--device {name}: MPS is not available here; use --device cpu")
    elif device.type not in ("cpu", "cuda", "mps"):
        raise UserError(f"--device {name}: unsupported device type {device.type!r}; use cpu or cuda")
    return device
