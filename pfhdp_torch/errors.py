"""One exception hierarchy for the library.

Every error a user can trigger with bad input is a :class:`PFHDPError`; errors about
values (shapes, probabilities, file contents) are also :class:`ValueError` so that
callers that catch ``ValueError`` keep working.
"""

from __future__ import annotations

__all__ = [
    "PFHDPError",
    "GameValidationError",
    "ModelFileError",
    "PlanningError",
    "TrackerFailed",
    "TraceFileError",
    "RationalityUnidentifiedWarning",
    "FitError",
    "OutputPathError",
    "ResourceLimitError",
    "DeviceError",
]


class PFHDPError(Exception):
    """Base class of every error raised by ``pfhdp_torch``."""


class GameValidationError(PFHDPError, ValueError):
    """A :class:`~pfhdp_torch.game.CIRLGame` was built from inconsistent tensors."""


class ModelFileError(PFHDPError, ValueError):
    """A declarative model file (``models/*.toml``) is missing, malformed or invalid."""


class PlanningError(PFHDPError, ValueError):
    """A planner could not produce a result (e.g. value iteration did not converge)."""


class TrackerFailed(PFHDPError, ValueError):
    """The belief-of-belief particle filter lost every hypothesis (all weights zero)."""


class TraceFileError(PFHDPError, ValueError):
    """A file of recorded human traces is malformed or inconsistent with its game; the
    message names the file, line and field of the first problems."""


class RationalityUnidentifiedWarning(UserWarning):
    """Every recorded human action is optimal, so the likelihood never decreases in β and
    the estimate of β is set by its prior (no finite β maximises the likelihood)."""


class FitError(PFHDPError, ValueError):
    """Fitting β to traces cannot be set up (inconsistent traces and settings) or failed."""


class OutputPathError(PFHDPError, ValueError):
    """An output path cannot be used (not writable, not a folder, or it would overwrite
    one of the run's inputs or other outputs); the message names the flag."""


class ResourceLimitError(PFHDPError, ValueError):
    """A run would need more memory or time than the limit; the message names the setting
    that drives the estimate (``--force`` runs it anyway)."""


class DeviceError(PFHDPError, ValueError):
    """A device (``--device``, ``device=``) is not a valid torch device or is not
    available on this machine; the message names the flag or argument."""
