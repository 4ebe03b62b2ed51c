"""Start-up of a SLAM process: how long it has been running (``run.json``'s ``first_pose_s``,
the time from the process's start to its first pose, issue 19)."""

from __future__ import annotations

import logging
import os
import time

__all__ = ["first_pose_age_s", "process_age_s"]

log = logging.getLogger(__name__)


def _proc_age_s() -> float:
    """Seconds since this process started, from /proc (Linux; 10 ms clock ticks): the system's
    uptime minus the process's start tick (field 22 of /proc/self/stat)."""
    with open("/proc/self/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()  # the command name may hold spaces
    start = int(fields[19]) / os.sysconf("SC_CLK_TCK")
    with open("/proc/uptime", encoding="ascii") as f:
        return float(f.read().split()[0]) - start


def process_age_s() -> float:
    """Seconds since this process was started (not since Python began running code).

    /proc where it exists; elsewhere psutil's creation time, whose boot-time base is whole
    seconds on some systems, so that figure may be up to a second off (logged at debug).
    """
    try:
        return max(_proc_age_s(), 0.0)
    except (OSError, ValueError, IndexError):
        import psutil

        log.debug("no /proc: process age from psutil's creation time (up to ~1 s coarse)")
        return max(time.time() - psutil.Process().create_time(), 0.0)


def first_pose_age_s() -> float:
    """:func:`process_age_s` at the first pose, logged (INFO): the start-up a user waits."""
    age = process_age_s()
    log.info("first pose %.2f s after the process started", age)
    return age
