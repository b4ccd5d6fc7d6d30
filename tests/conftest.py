"""Test-session set-up shared by every test file."""

from __future__ import annotations

import signal

import pytest


@pytest.fixture(autouse=True, scope="session")
def _sigint_as_from_a_terminal():
    """The Ctrl-C tests send SIGINT to child processes. A suite started in the background
    of a non-interactive shell (``make test &``) inherits SIGINT as ignored, and so would
    every child — a pfhdp command rightly keeps an ignored SIGINT ignored. Give this
    process Python's own handler for the session, so that children start with the default
    disposition, as from a terminal."""
    before = signal.getsignal(signal.SIGINT)
    if before is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    if before is signal.SIG_IGN:
        signal.signal(signal.SIGINT, before)
