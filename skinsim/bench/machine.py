"""Where the bench's numbers come from: the machine (CPUs, CPU model, RAM, load) and the versions
of what it ran, recorded in ``bench.json`` at the start and the end of a bench; and the CPU time
the hypervisor gave to other guests while a timing ran (:func:`cpu_ticks`, :func:`steal_share`: a
shared virtual machine's "slow minutes" show there, not in the load average). Reads ``/proc``;
writes nothing.
"""

from __future__ import annotations

import os
import platform
import sys
from typing import Any

import numpy as np

__all__ = ["machine", "cpu_ticks", "steal_share"]


def machine() -> dict:
    """Where the numbers come from: CPUs, CPU model, RAM, load, versions."""
    info: dict[str, Any] = {
        "nproc": os.cpu_count(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "numpy": np.__version__,
    }
    try:
        info["cpus_usable"] = len(os.sched_getaffinity(0))
    except AttributeError:
        pass
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            models = [line.split(":", 1)[1].strip() for line in fh if line.startswith("model name")]
        info["cpu_model"] = models[0] if models else platform.processor()
    except OSError:
        info["cpu_model"] = platform.processor()
    try:
        with open("/proc/meminfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("MemTotal:"):
                    info["ram_gib"] = round(int(line.split()[1]) / 2**20, 1)
    except OSError:
        pass
    try:
        info["load_average"] = list(os.getloadavg())
    except OSError:
        pass
    ticks = cpu_ticks()
    if ticks is not None:
        info["cpu_ticks"] = ticks
    for name in ("dask", "distributed", "numba", "scipy"):
        try:
            info[name] = __import__(name).__version__
        except Exception:
            pass
    return info


#: The fields of the ``cpu`` line of ``/proc/stat`` (clock ticks since boot, every CPU summed).
_TICKS = ("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal")


def cpu_ticks() -> dict | None:
    """The machine's CPU time since boot by kind (clock ticks, all CPUs), None where ``/proc/stat``
    is not there. ``steal`` is time the virtual CPUs were ready but the hypervisor ran another
    guest."""
    try:
        with open("/proc/stat", encoding="utf-8") as fh:
            fields = fh.readline().split()
    except OSError:
        return None
    if not fields or fields[0] != "cpu":
        return None
    return {k: int(v) for k, v in zip(_TICKS, fields[1:], strict=False)}


def steal_share(before: dict | None, after: dict | None) -> float | None:
    """The share of the CPU time between two :func:`cpu_ticks` that was stolen (0 to 1), None when
    either is unknown or no time passed."""
    if not before or not after:
        return None
    total = sum(after.get(k, 0) - before.get(k, 0) for k in _TICKS)
    return None if total <= 0 else (after.get("steal", 0) - before.get("steal", 0)) / total
