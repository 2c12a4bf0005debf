"""What a real-time Python loop on Linux should have, applied where the machine allows it.

- CPU affinity: one core, so the loop never migrates and keeps its caches warm;
- the garbage collector frozen and disabled for the run: a full collection costs milliseconds,
  many periods at 2-10 kHz; the loops allocate little, and the collector runs again after;
- SCHED_FIFO, where permitted (root or CAP_SYS_NICE): the loop preempts ordinary processes.
  Where it is refused, the loop runs under SCHED_OTHER and says so.

Used by the runners of ``drive run`` on a bus, ``drive sim --realtime`` and ``drive bench loop``.
"""

from __future__ import annotations

import gc
import os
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
