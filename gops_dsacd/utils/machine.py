"""What the benchmarks print about the machine, and their wait for a quiet one (the cores may be shared)."""
from __future__ import annotations

import os
import platform
import time


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            return next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or "unknown"


def wait_for_quiet(limit: float, max_wait_min: int) -> None:
    """Wait (up to max_wait_min minutes) until the 1-minute load average is below `limit`; warn if it never is."""
    for _ in range(max_wait_min):
        if os.getloadavg()[0] <= limit:
            return
        print(f"# load {os.getloadavg()[0]:.2f} > {limit}: waiting 60 s", flush=True)
        time.sleep(60)
    load = os.getloadavg()[0]  # read after the last wait (it warned without looking, also with max_wait_min 0)
    if load > limit:
        print(f"# WARNING: load still {load:.2f}; timings below are pessimistic", flush=True)
