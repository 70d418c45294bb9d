"""What a benchmark report says about the machine's load while it ran."""

from __future__ import annotations

import os


def load_note(when: str) -> str:
    """The 1-minute load average `when` (e.g. "at the end"); that other jobs shared the machine, and
    so absolute times are pessimistic, only when the load is above the core count."""
    load, cores = os.getloadavg()[0], os.cpu_count() or 1
    shared = " (above the core count: other jobs shared the machine, so absolute times are pessimistic)"
    return f"1-minute load average {load:.1f} {when}" + (shared if load > cores else "")
