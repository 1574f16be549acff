"""How many torch CPU threads to use: as many as there are cores free right now.

PyTorch's CPU kernels split work into one chunk per thread and wait for the
slowest chunk. When another process holds a core, the thread scheduled on it
gets a fraction of that core and every kernel waits for it: on two cores with
one busy process, a training step took 7.9 s with two threads and 1.8 s with
one. So the thread count follows the *free* cores, not the core count:

    threads = max(1, min(usable cores, floor(free cores + 0.2)))

``free cores`` is the idle share of the cores this process may run on
(``os.sched_getaffinity``), measured from ``/proc/stat`` over a short sample
(0.25 s by default) taken while this process itself is idle, e.g. between
training epochs; where ``/proc/stat`` cannot be read it is ``usable cores``
minus the one-minute load average. The 0.2 makes a core count as free only
when it is at least 80 % idle: a core that is busy a third of the time
already costs more than the second thread gains.

>>> 1 <= auto_threads() <= len(os.sched_getaffinity(0))
True
"""
from __future__ import annotations

import math
import os
import time


def usable_cores() -> int:
    """Cores this process may run on (its affinity mask; ``os.cpu_count()`` where there is none)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _cpu_times(cpus: set[int]) -> dict[int, tuple[int, int]] | None:
    """``{cpu: (idle jiffies, total jiffies)}`` from /proc/stat, or None when unreadable."""
    try:
        with open("/proc/stat") as fh:
            lines = fh.read().splitlines()
    except OSError:
        return None
    out = {}
    for line in lines:
        name, *fields = line.split()
        if not name.startswith("cpu") or name == "cpu":
            continue
        try:
            cpu = int(name[3:])
            vals = [int(v) for v in fields[:8]]
        except ValueError:
            continue
        if cpu in cpus and len(vals) >= 5:
            out[cpu] = (vals[3] + vals[4], sum(vals))  # idle + iowait, all
    return out or None


def free_cores(sample_s: float = 0.25) -> float:
    """Idle cores (a float) among the usable ones, measured over ``sample_s`` seconds."""
    try:
        cpus = set(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = set(range(os.cpu_count() or 1))
    a = _cpu_times(cpus)
    if a is not None:
        time.sleep(sample_s)
        b = _cpu_times(cpus)
        if b is not None:
            free = 0.0
            for cpu, (idle0, total0) in a.items():
                idle1, total1 = b.get(cpu, (idle0, total0))
                if total1 > total0:
                    free += min(1.0, max(0.0, (idle1 - idle0) / (total1 - total0)))
                else:
                    free += 1.0  # no tick counted in the sample: nothing ran there
            return free
    try:
        return max(0.0, len(cpus) - os.getloadavg()[0])
    except OSError:
        return float(len(cpus))


def auto_threads(sample_s: float = 0.25) -> int:
    """The thread count of the module docstring's rule."""
    return threads_for(free_cores(sample_s), usable_cores())


def threads_for(free: float, usable: int) -> int:
    """``max(1, min(usable, floor(free + 0.2)))``.

    >>> threads_for(2.0, 2), threads_for(1.05, 2), threads_for(1.7, 2), threads_for(0.1, 2)
    (2, 1, 1, 1)
    """
    return max(1, min(int(usable), math.floor(free + 0.2)))
