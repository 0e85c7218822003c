"""Real-time settings of the sampling thread, as far as the system grants them."""

from __future__ import annotations

import logging
import os
import sys

from sinsd.config import DaemonConfig
from sinsd.transport.status import Sched

__all__ = ["apply"]

log = logging.getLogger("sinsd")


def apply(d: DaemonConfig, sched: Sched) -> None:
    """GIL switch interval, CPU affinity and SCHED_FIFO of the calling (sampling)
    thread; what was granted goes into ``sched``. A refusal is a warning, not an error."""
    sys.setswitchinterval(d.switch_interval_s)
    if d.cpu_affinity:
        try:
            os.sched_setaffinity(0, set(d.cpu_affinity))
            sched.affinity = sorted(os.sched_getaffinity(0))
        except (OSError, ValueError) as exc:
            log.warning(
                "cannot pin the sampling thread to CPUs %s (%s); running on any",
                list(d.cpu_affinity),
                exc,
            )
    if d.sched_priority > 0:
        try:
            # RESET_ON_FORK: threads started later (none on the hot path) stay SCHED_OTHER.
            os.sched_setscheduler(
                0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(d.sched_priority)
            )
            sched.policy, sched.priority = "fifo", d.sched_priority
        except (OSError, AttributeError) as exc:
            log.warning(
                "cannot set SCHED_FIFO priority %d (%s); staying at SCHED_OTHER. Grant "
                "LimitRTPRIO= in the unit (and check CONFIG_RT_GROUP_SCHED)",
                d.sched_priority,
                exc,
            )
