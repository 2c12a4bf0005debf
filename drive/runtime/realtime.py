"""What a real-time Python loop on Linux should have, applied where the machine allows it.

One core (CPU affinity), the garbage collector frozen and disabled for the run, SCHED_FIFO where
permitted (else SCHED_OTHER, said so), and the busy-wait window ``--spin-us`` measured at start
(``wakeup_lateness_s``, ``default_spin_s``; under SCHED_FIFO at most ``FIFO_SPIN_SHARE`` of the
period); docs/design.md ("Timing contract") says why. Used by ``drive run`` on a bus (the host at
``HOST_FIFO_PRIORITY``), ``drive sim --realtime`` and ``drive bench loop``.
"""

from __future__ import annotations

import gc
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress


@contextmanager
def realtime_process(
    cpu: int | None = None, fifo_priority: int | None = 10
) -> Iterator[dict[str, str]]:
    """Apply real-time settings to this process for the duration of the block.

    Parameters
    ----------
    cpu : int or None
        Core to pin to; None picks the highest-numbered core this process may use.
    fifo_priority : int or None
        SCHED_FIFO priority (1-99) to ask for; None keeps the normal scheduler.

    Yields
    ------
    dict of str to str
        What was applied: ``affinity``, ``gc``, ``scheduler``.
    """
    applied: dict[str, str] = {}
    old_affinity: set[int] | None = None
    old_policy: int | None = None
    try:
        old_affinity = os.sched_getaffinity(0)
        target = max(old_affinity) if cpu is None else cpu
        os.sched_setaffinity(0, {target})
        applied["affinity"] = f"cpu {target}"
    except (AttributeError, OSError) as exc:
        applied["affinity"] = f"not set ({exc.__class__.__name__})"
    gc.collect()
    gc.freeze()
    gc.disable()
    applied["gc"] = "frozen and disabled"
    if fifo_priority is None:
        applied["scheduler"] = "SCHED_OTHER (not asked)"
    else:
        try:
            old_policy = os.sched_getscheduler(0)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo_priority))
            applied["scheduler"] = f"SCHED_FIFO priority {fifo_priority}"
        except (AttributeError, OSError) as exc:
            old_policy = None
            applied["scheduler"] = f"SCHED_OTHER (SCHED_FIFO refused: {exc.__class__.__name__})"
    try:
        yield applied
    finally:
        gc.enable()
        gc.unfreeze()
        if old_policy is not None:
            with suppress(OSError):
                os.sched_setscheduler(0, old_policy, os.sched_param(0))
        if old_affinity is not None:
            with suppress(OSError):
                os.sched_setaffinity(0, old_affinity)


SPIN_MARGIN = 3.0
"""The default spin is this many times the measured wake-up lateness (its 90th percentile)."""
SPIN_MIN_S = 50e-6
"""The default spin is never below this, s: the lateness of a quiet bare-metal machine."""
CALIBRATION_WAITS = 40
"""Blocked waits of ``CALIBRATION_SLEEP_S`` timed by ``wakeup_lateness_s`` (about 10-20 ms)."""
CALIBRATION_SLEEP_S = 200e-6


def wakeup_lateness_s(
    waits: int = CALIBRATION_WAITS, sleep_s: float = CALIBRATION_SLEEP_S
) -> float:
    """How late a blocked wait wakes up on this machine now: the 90th percentile, s.

    A runner that waits on the bus with a timeout sleeps on the same kernel timer; in a
    virtual machine whose idle vCPU halts it wakes up 50-300 us late, on bare metal tens.
    """
    late = []
    for _ in range(waits):
        t0 = time.perf_counter()
        time.sleep(sleep_s)
        late.append(time.perf_counter() - t0 - sleep_s)
    late.sort()
    return max(0.0, late[int(0.9 * (len(late) - 1))])


def default_spin_s(period_s: float, lateness_s: float, share: float) -> float:
    """The busy-wait window for a loop of period ``period_s`` on a machine this late.

    ``SPIN_MARGIN`` times the lateness, at least ``SPIN_MIN_S``, at most ``share`` of the
    period: ``HOST_SPIN_SHARE`` for a host, which may poll all the time (it then answers a
    Feedback as soon as the kernel has it), ``ECU_SPIN_SHARE`` for an ECU, which polls in
    windows and so leaves its core half free (two loops polling all the time on a two-core
    virtual machine get it stopped by its hypervisor).
    """
    return min(share * period_s, max(SPIN_MIN_S, SPIN_MARGIN * lateness_s))


HOST_SPIN_SHARE = 1.0
"""A host's default spin may be its whole period (``default_spin_s``) under SCHED_OTHER."""
ECU_SPIN_SHARE = 0.5
"""An ECU's default spin is at most half its period (``default_spin_s``)."""
FIFO_SPIN_SHARE = 0.5
"""Under SCHED_FIFO a default spin is at most this share of the period: a SCHED_FIFO loop that
never sleeps is stopped by the kernel's real-time throttling (``sched_rt_runtime_us``: 50 ms of
every second; a host polling all the time so ended in WATCHDOG)."""
HOST_FIFO_PRIORITY = 5
"""The SCHED_FIFO priority `drive run` asks for on a bus: below `drive sim`'s ECU (10), which
must win a core they share. Under SCHED_OTHER the host lost its core to other work on a loaded
machine for 3-5 ms at a time (four missed deadlines in a row; docs/performance.md)."""


def spin_for(
    given_s: float | None, period_s: float, share: float, *, in_process: bool = False
) -> tuple[float, str]:
    """The spin to run with, and how it was chosen: ``given_s`` (``--spin-us``) as it is, or
    None measured now (``wakeup_lateness_s``, ``default_spin_s``; under SCHED_FIFO ``share``
    at most ``FIFO_SPIN_SHARE``); 0 on a bus whose peers run in this process (python-can's
    ``virtual``), from which polling would take the GIL."""
    if given_s is not None:
        if given_s > FIFO_SPIN_SHARE * period_s and _under_fifo():
            return given_s, "--spin-us; over half the period under SCHED_FIFO: may be throttled"
        return given_s, "--spin-us"
    if in_process:
        return 0.0, "auto: the virtual bus's peers run in this process"
    if _under_fifo():
        share = min(share, FIFO_SPIN_SHARE)
    late = wakeup_lateness_s()
    return default_spin_s(period_s, late, share), f"auto: wake-up lateness p90 {late * 1e6:.0f} us"


def _under_fifo() -> bool:
    """Whether this process runs under SCHED_FIFO."""
    try:
        return os.sched_getscheduler(0) == os.SCHED_FIFO
    except (AttributeError, OSError):
        return False
