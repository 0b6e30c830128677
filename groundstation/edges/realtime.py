"""SCHED_FIFO for the flight-critical processes: ``fly``, ``mock`` and ``demo``, and the benches.

Why: on a loaded host the CFS scheduler can let a runnable process wait tens to hundreds of
milliseconds, and a pose that waits that long is rejected as stale (figures: ``bench --only
e2e`` and the notes). A browser on the dashboard, on the same machine, is exactly such a load:
software WebGL in headless Chromium takes more than a core. The kernel's RT throttling
(sched_rt_runtime_us) still leaves other processes their share.

Priorities are raised after a process's set-up (a tube design or numba compiling the physics is
seconds of CPU that must not run at RT priority), for every thread at once; threads started
later inherit the policy. Children that are not flight-critical (a browser, a build thread) are
put back to normal scheduling with :func:`to_normal_priority`.
"""

from __future__ import annotations

import contextlib
import gc
import os
import sys

from groundstation.errors import UsageError

DEFAULT_PRIORITY = 10
"""SCHED_FIFO priority of our processes: above every normal process, below the kernel's own
RT threads (50+ on PREEMPT_RT kernels)."""


GIL_SWITCH_INTERVAL_S = 0.0005
"""The service processes' ``sys.setswitchinterval``: how long the control loop's thread waits, at
most, for the GIL held by another thread of the process (the dashboard's push and websocket
threads) before CPython makes that thread drop it. CPython's default (5 ms) would let a busy
dashboard delay a control tick by milliseconds."""


def bound_gil_wait() -> None:
    """Set this process's GIL switch interval to :data:`GIL_SWITCH_INTERVAL_S`."""
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)


def freeze_heap() -> None:
    """Collect the set-up's garbage, then put every object alive out of the garbage collector's
    reach (``gc.freeze``), right before a service's loop starts.

    Why: ``fly`` flies with ~93,000 objects tracked by the collector, and CPython's full
    (generation 2) collection walks them all: 51-66 ms of a stopped control loop, 5-7 missed
    ticks at 120 Hz, once in a 10^4-tick flight (``bench.e2e --trace``). Frozen, ~3,700 are left
    to walk and a full collection takes ~1 ms. The frozen objects are freed by reference
    counting as before; only cycles among them are kept, and ``collect`` first leaves none that
    are already garbage."""
    gc.collect()
    gc.freeze()


def realtime_permitted() -> bool:
    """Whether this process may use SCHED_FIFO (tried on itself, then put back)."""
    if not hasattr(os, "SCHED_FIFO"):
        return False
    before = os.sched_getscheduler(0)
    param = os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except PermissionError:
        return False
    os.sched_setscheduler(0, before, param)
    return True


def set_policy_all_threads(policy: int, priority: int, pid: int | None = None) -> int:
    """Every thread of process ``pid`` (default this one) to ``policy`` at ``priority``;
    returns how many threads were changed (threads that end meanwhile are skipped)."""
    task_dir = f"/proc/{'self' if pid is None else pid}/task"
    tids = [int(t) for t in os.listdir(task_dir)] if os.path.isdir(task_dir) else [0]
    n = 0
    for tid in tids:
        with contextlib.suppress(ProcessLookupError):
            os.sched_setscheduler(tid, policy, os.sched_param(priority))
            n += 1
    return n


def enable_realtime(priority: int = DEFAULT_PRIORITY) -> int:
    """Put every thread of this process under SCHED_FIFO at ``priority``; returns how many
    threads were changed. A priority outside 1..99 or no permission: :class:`UsageError`."""
    if not 1 <= priority <= 99:
        raise UsageError(f"--realtime {priority}: the SCHED_FIFO priority must be in 1..99")
    try:
        return set_policy_all_threads(os.SCHED_FIFO, priority)
    except PermissionError:
        raise UsageError(
            f"--realtime {priority}: not permitted (SCHED_FIFO needs root, CAP_SYS_NICE or an "
            "rtprio limit in /etc/security/limits.conf)"
        ) from None


def to_normal_priority() -> None:
    """This thread (or a child between fork and exec) back to normal scheduling, if it is not."""
    if hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) != os.SCHED_OTHER:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
