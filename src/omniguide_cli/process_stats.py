"""What the kernel says of a running process: its CPU time, for the fleet's cost and the benchmarks."""
from __future__ import annotations

import os
from pathlib import Path

CLOCK_TICKS = os.sysconf("SC_CLK_TCK")   # the unit of /proc/<pid>/stat's utime and stime (USER_HZ)


def cpu_seconds(pid: int) -> float | None:
    """utime + stime of a process [s], None once it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()   # after "pid (comm) "
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS
