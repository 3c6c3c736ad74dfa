"""What the benchmarks ran on: the CPU's model name (every script prints it beside its numbers)."""
from __future__ import annotations

import platform


def cpu_model() -> str:
    """/proc/cpuinfo's "model name" (Linux), else what platform knows."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()
