"""Numerical helpers shared by the planners, the tracker and the loop."""

from __future__ import annotations

import contextlib
import math

import torch

__all__ = ["MAX_RATIONALITY", "constant_exp", "episode_uniforms", "flush_denormal",
           "tie_tolerance"]

#: largest rationality (β, β_R, λ_R) accepted from files and flags: beyond it a Boltzmann
#: agent is deterministic to every printed digit, and β · Q overflows float32 near 1e38
MAX_RATIONALITY = 1e6

#: relative width of a numerical tie in an argmax, in units of the dtype's eps
TIE_ULPS = 16


def tie_tolerance(m: torch.Tensor) -> torch.Tensor:
    """Entries within this of the maximum ``m`` count as ties in an argmax:
    ``16 · eps · max(1, |m|)`` (mathematically equal utilities computed in another order
    differ by a few ulps)."""
    return (TIE_ULPS * torch.finfo(m.dtype).eps) * m.abs().clamp_min(1.0)


def episode_uniforms(generators, dtype, shape: tuple[int, ...] = (),
                     device: torch.device | None = None) -> torch.Tensor:
    """U[0, 1) draws of ``shape`` per episode, each from its own generator, ``[batch, *shape]``.

    Drawn where the generators are (the CPU for :func:`make_generators`'s) and then moved
    to ``device``: the same seeds give the same numbers on every device."""
    u = torch.stack([torch.rand(shape, generator=g, dtype=dtype, device=g.device)
                     for g in generators])
    return u if device is None else u.to(device)


def _denormals_flushed() -> bool:
    # a subnormal float32 times one reads back as zero when the CPU flushes subnormals
    x = torch.tensor([1e-40], dtype=torch.float32, device="cpu")
    return bool((x * 1.0)[0] == 0)


_depth = 0  # nesting level of flush_denormal blocks (no re-probing inside one)


@contextlib.contextmanager
def flush_denormal():
    """Flush subnormal floats to zero inside the block, restoring the previous mode after.

    Beliefs and particle weights routinely carry entries below the smallest normal float
    (products of small likelihoods); CPU arithmetic on subnormals is one to two orders of
    magnitude slower, which made a ChefWorld interaction step ~6× slower. Flushing changes
    values by less than ``torch.finfo(dtype).tiny``.
    """
    global _depth
    if _depth:
        _depth += 1
        try:
            yield
        finally:
            _depth -= 1
        return
    before = _denormals_flushed()
    if not before:
        torch.set_flush_denormal(True)
    _depth = 1
    try:
        yield
    finally:
        _depth = 0
        if not before:
            torch.set_flush_denormal(False)


def constant_exp(log_param: torch.Tensor, cache: dict):
    """exp(log_param): a tensor when it requires grad, else a Python float cached until the
    parameter is modified (in-place updates bump ``Tensor._version``)."""
    if log_param.requires_grad:
        return log_param.exp()
    key = (id(log_param), log_param._version)
    if cache.get("key") != key:
        cache["key"], cache["value"] = key, math.exp(float(log_param))
    return cache["value"]
