"""``python -m pfhdp_torch …`` and the ``pfhdp`` command (both run :func:`pfhdp_torch.cli.main`).

Ctrl-C during start-up: from this module's first line until :func:`~pfhdp_torch.cli.main`
has imported torch, a SIGINT prints ``pfhdp: interrupted`` and ends the process at once
with code 130. Nothing has been computed or written by then, and an interrupt raised as
:class:`KeyboardInterrupt` inside a library's import can be swallowed by it (torch's
optional import of numpy catches every error and runs on, half-imported). From then on
the interrupt is an exception again, so that staged outputs are removed on the way out.
SIGTERM is handled alike (``pfhdp: terminated``, exit code 143).
"""

import os
import signal
import sys


def _interrupted_during_start_up(signum, frame):  # nothing is written yet: leave now
    os.write(2, b"pfhdp: interrupted\n")
    os._exit(130)


def _terminated_during_start_up(signum, frame):  # SIGTERM alike: one line, 128 + 15
    os.write(2, b"pfhdp: terminated\n")
    os._exit(143)


if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:  # an inherited "ignore" stays
    signal.signal(signal.SIGINT, _interrupted_during_start_up)
if signal.getsignal(signal.SIGTERM) is not signal.SIG_IGN:
    signal.signal(signal.SIGTERM, _terminated_during_start_up)

from .cli import main  # noqa: E402

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main())
