"""A child process that goes when its parent goes (Linux ``PR_SET_PDEATHSIG``).

``groundstation demo`` keeps its mock vehicle out of the terminal's process group, so that
Ctrl-C reaches the demo alone: the demo lands the vehicle through the mock, then stops it. A
demo killed with SIGKILL cannot stop anything, so the kernel does it: a child that asked for a
parent-death signal receives it when the parent exits (``prctl(2)``). The signal is sent when the
*thread* that started the child exits, so children are started from the main thread.

Elsewhere than Linux nothing is asked for (the demo's children then rely on its ``finally``).
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
from collections.abc import Callable

PR_SET_PDEATHSIG = 1
"""``prctl`` option number (<linux/prctl.h>)."""


def _prctl() -> Callable[..., int] | None:
    if not sys.platform.startswith("linux"):
        return None
    prctl: Callable[..., int] = ctypes.CDLL(None, use_errno=True).prctl
    return prctl


class ParentDeathSignal:
    """``preexec_fn`` for :class:`subprocess.Popen`: the child gets ``sig`` when this process exits.

    Built in the parent (loading libc after ``fork`` in a threaded parent could deadlock);
    called in the child between ``fork`` and ``exec`` (the setting survives ``exec``). If the
    parent died before the call, the child sends itself ``sig`` at once.
    """

    def __init__(
        self, sig: signal.Signals = signal.SIGTERM, then: Callable[[], None] | None = None
    ) -> None:
        self.sig = sig
        self._parent_pid = os.getpid()
        self._prctl = _prctl()
        self._then = then

    def __call__(self) -> None:
        if self._prctl is not None:
            self._prctl(PR_SET_PDEATHSIG, int(self.sig), 0, 0, 0)
            if os.getppid() != self._parent_pid:
                os.kill(os.getpid(), self.sig)
        if self._then is not None:
            self._then()


def die_with_parent(parent_pid: int, sig: signal.Signals = signal.SIGTERM) -> None:
    """In a freshly started child (no other threads yet): receive ``sig`` when ``parent_pid``
    exits, or now if it already has."""
    prctl = _prctl()
    if prctl is None:
        return
    prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
    if os.getppid() != parent_pid:
        os.kill(os.getpid(), sig)
