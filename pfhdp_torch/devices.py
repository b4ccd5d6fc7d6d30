"""Which device a run computes on (``device=`` of the builders, ``--device`` of the CLI).

Every tensor of a run lives on the device of its :class:`~pfhdp_torch.game.CIRLGame`:
the planners, the robot, the human, the tracker and the interaction records take the
device from the game they are built on (``cfg.build_game(device=…)``,
``build_agents(cfg, …, device=…)`` or ``game.to(device)``). Random numbers are drawn on
the CPU from each episode's ``torch.Generator`` and then moved to the device
(:func:`~pfhdp_torch._numerics.episode_uniforms`), so the same seeds give the same draws
on every device and a CPU and a GPU run differ only by floating-point arithmetic.
"""

from __future__ import annotations

import torch

from .errors import DeviceError

__all__ = ["DEVICE_TYPES", "canonical_device", "device_problem", "resolve_device"]

#: device types a run may be asked to use
DEVICE_TYPES = ("cpu", "cuda", "mps")


def canonical_device(device: str | torch.device) -> torch.device:
    """``device`` with its index filled in where torch fills it in for a tensor (``cuda``
    is the current CUDA device), so that it compares equal to a tensor's ``.device``."""
    dev = torch.device(device)
    if dev.type == "cuda" and dev.index is None:
        return torch.device("cuda", torch.cuda.current_device())
    if dev.type == "mps" and dev.index is None:
        return torch.device("mps", 0)
    return dev


def resolve_device(spec: str | torch.device | None, *, where: str = "device") -> torch.device:
    """The ``torch.device`` of ``spec``, checked to exist on this machine.

    Args:
        spec: ``"cpu"``, ``"cuda"``, ``"cuda:N"``, ``"mps"``, a ``torch.device``, or
            ``None`` (the CPU).
        where: what to name in the error (a flag such as ``--device``, or an argument).
    Raises:
        DeviceError: ``spec`` is not a device torch knows, not one of
            :data:`DEVICE_TYPES`, or not available here (no CUDA, index out of range,
            no MPS).
    """
    if spec is None:
        return torch.device("cpu")
    problem = device_problem(spec)
    if problem is not None:
        raise DeviceError(f"{where} {spec}: {problem}")
    return canonical_device(spec)


def device_problem(spec: str | torch.device) -> str | None:
    """Why ``spec`` cannot be used as a device here, or ``None`` when it can."""
    try:
        dev = torch.device(spec)
    except (RuntimeError, TypeError, ValueError):
        return "not a device; expected one of cpu, cuda, cuda:N or mps"
    if dev.type not in DEVICE_TYPES:
        return f"device type {dev.type!r} is not supported; expected cpu, cuda, cuda:N or mps"
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            return ("CUDA is not available on this machine (torch.cuda.is_available() is "
                    "False); use cpu")
        n = torch.cuda.device_count()
        if dev.index is not None and dev.index >= n:
            return f"this machine has {n} CUDA device(s), cuda:0 … cuda:{n - 1}"
    if dev.type == "mps" and not torch.backends.mps.is_available():
        return ("MPS is not available on this machine (torch.backends.mps.is_available() "
                "is False); use cpu")
    if dev.type == "cpu" and dev.index not in (None, 0):
        return "the CPU device has no index; use cpu"
    return None
