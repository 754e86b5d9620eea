"""CPU time of ``calwatch --help``, ``calwatch calibrate --help`` and
``calwatch calibrate intrinsics --help`` (issue 13: each under 0.5 s of CPU).

Each command runs as a child process (the installed ``calwatch`` script when it is beside this
Python, else ``python -m service.cli``); its CPU time is the user + system time of the child,
from ``resource.getrusage(RUSAGE_CHILDREN)`` before and after it. A plain ``python -c pass``
is measured the same way: the interpreter's own start-up, which no command can go below.
Rows give the median, the 90th percentile and the largest of the runs (quick: 5 runs each;
full: 20); the verdict is on the 90th percentile, so that one run slowed by something else on
the machine (a 5.7 s outlier was seen once at load average 11, not reproduced in 25 more runs)
does not decide it, and the largest is printed beside it.
"""

from __future__ import annotations

import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

TARGET_CPU_S = 0.5
COMMANDS: dict[str, list[str]] = {
    "calwatch_help": ["--help"],
    "calibrate_help": ["calibrate", "--help"],
    "calibrate_intrinsics_help": ["calibrate", "intrinsics", "--help"],
}


def _calwatch() -> list[str]:
    script = Path(sys.executable).with_name("calwatch")
    return [str(script)] if script.exists() else [sys.executable, "-m", "service.cli"]


def _child_cpu_s(cmd: list[str]) -> tuple[float, float]:
    """(CPU seconds, wall seconds) of one run of ``cmd``; it must exit 0."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, timeout=60)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise RuntimeError(f"{cmd} exited {done.returncode}: {done.stderr.decode()[-300:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return cpu, wall


def measure(runs: int) -> dict[str, dict[str, float]]:
    """name -> {median, p90, max, wall_median} over ``runs`` runs (one warm-up run first)."""
    base = _calwatch()
    cmds = {"python_startup": [sys.executable, "-c", "pass"]}
    cmds.update({k: base + v for k, v in COMMANDS.items()})
    out: dict[str, dict[str, float]] = {}
    for name, cmd in cmds.items():
        _child_cpu_s(cmd)  # warm the page cache and the .pyc files
        cpu, wall = zip(*(_child_cpu_s(cmd) for _ in range(runs)), strict=True)
        out[name] = {
            "median": statistics.median(cpu),
            "p90": sorted(cpu)[min(len(cpu) - 1, round(0.9 * (len(cpu) - 1)))],
            "max": max(cpu),
            "wall_median": statistics.median(wall),
        }
    return out


def run(quick: bool = False) -> list[dict[str, Any]]:
    runs = 5 if quick else 20
    res = measure(runs)
    rows: list[dict[str, Any]] = []
    for name, r in res.items():
        target = "" if name == "python_startup" else f"; target < {TARGET_CPU_S} s"
        verdict = (
            ""
            if name == "python_startup"
            else ("; meets the target" if r["p90"] < TARGET_CPU_S else "; OVER the target")
        )
        rows.append(
            {
                "benchmark": "cli",
                "metric": f"{name}_cpu_median",
                "value": round(r["median"], 3),
                "unit": "s",
                "note": f"user+sys of the child, median of {runs}{target}",
            }
        )
        rows.append(
            {
                "benchmark": "cli",
                "metric": f"{name}_cpu_p90",
                "value": round(r["p90"], 3),
                "unit": "s",
                "note": f"90th percentile of {runs}{verdict}",
            }
        )
        rows.append(
            {
                "benchmark": "cli",
                "metric": f"{name}_cpu_max",
                "value": round(r["max"], 3),
                "unit": "s",
                "note": f"largest of {runs}; wall median {r['wall_median']:.3f} s",
            }
        )
    return rows


if __name__ == "__main__":
    for row in run(quick="--quick" in sys.argv):
        print(f"{row['metric']:36s} {row['value']:8.3f} {row['unit']}  {row['note']}")
