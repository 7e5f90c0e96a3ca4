"""The CPU a figure was measured on, as the docs name it (scripts print it beside their tables)."""

from __future__ import annotations

import platform


def cpu_name() -> str:
    """The CPU as /proc/cpuinfo names it: model name, family and model (the machine type where
    /proc/cpuinfo is missing)."""
    info: dict[str, str] = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, val = line.partition(":")
                info.setdefault(key.strip(), val.strip())
    except OSError:
        return platform.processor() or platform.machine()
    name = info.get("model name", platform.machine())
    if "cpu family" in info and "model" in info:
        name += f" (family {info['cpu family']} model {info['model']})"
    return name
