"""The daemon's peak memory under the fleet load (psutil, resident set size).

The load of ``bench_fleet`` (13 rigs x 3 cameras at 5 Hz, JPEG 640x480, one ``calwatch serve``
on PostgreSQL) for 20 s (10 s quick), the daemon's RSS sampled every 0.2 s. Printed: RSS after
start-up and the rigs' imports (idle), the peak under load, and the growth between them. The
detection queue holds decoded images for its first 64 frames only (the rest stay in the spool),
so the peak is bounded by the queue, not by the load's length.
"""

from __future__ import annotations

import sys
from typing import Any

from bench.bench_fleet import N_RIGS, RATE_HZ, run_load

NAME = "memory"


def run(quick: bool = False) -> list[dict[str, Any]]:
    duration = 10.0 if quick else 20.0
    got = run_load(duration, sample_rss=True)
    if isinstance(got, str):
        return [{"benchmark": NAME, "metric": "skipped", "value": 0, "unit": "", "note": got}]
    mib = 2**20
    note = f"fleet load {N_RIGS}x3 cameras at {RATE_HZ:g} Hz for {duration:g} s"
    return [
        {
            "benchmark": NAME,
            "metric": "daemon_rss_idle",
            "value": round(got.rss_idle_bytes / mib, 1),
            "unit": "MiB",
            "note": "after start-up and the imports",
        },
        {
            "benchmark": NAME,
            "metric": "daemon_rss_peak",
            "value": round(got.rss_peak_bytes / mib, 1),
            "unit": "MiB",
            "note": f"{note}; {got.rss_samples} samples",
        },
        {
            "benchmark": NAME,
            "metric": "daemon_rss_growth",
            "value": round((got.rss_peak_bytes - got.rss_idle_bytes) / mib, 1),
            "unit": "MiB",
            "note": f"{got.acked} frames acknowledged, {got.backlog_after} queued at the end",
        },
    ]


if __name__ == "__main__":
    for row in run(quick="--quick" in sys.argv):
        print(row)
