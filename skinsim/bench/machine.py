"""Where the bench's numbers come from: the machine (CPUs, CPU model, RAM, load) and the versions
of what it ran, recorded in ``bench.json`` at the start and the end of a bench. Reads ``/proc``;
writes nothing.
"""

from __future__ import annotations

import os
import platform
import sys
from typing import Any

import numpy as np

__all__ = ["machine"]


def machine() -> dict:
    """Where the numbers come from: CPUs, CPU model, RAM, load, versions."""
    info: dict[str, Any] = {"nproc": os.cpu_count(), "platform": platform.platform(),
                            "python": sys.version.split()[0], "numpy": np.__version__}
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
                    info["ram_gib"] = round(int(line.split()[1]) / 2 ** 20, 1)
    except OSError:
        pass
    try:
        info["load_average"] = list(os.getloadavg())
    except OSError:
        pass
    for name in ("dask", "distributed", "numba", "scipy"):
        try:
            info[name] = __import__(name).__version__
        except Exception:
            pass
    return info
