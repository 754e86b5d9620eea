"""``python -m bench [NAME ...] [--quick | --full]``: run benchmarks, print one table, write results.

Each module ``bench/bench_<name>.py`` defines ``run(quick: bool = False) -> list[dict]``, one
dict per measured figure: ``{"benchmark", "metric", "value", "unit", "note"?}``.

Every benchmark runs in its own process (its memory and threads die with it) under a time
budget (``BUDGETS``): a benchmark past its budget is killed and the table says so, so
``make bench`` ends in under 15 minutes on a 2-core machine (``TOTAL_BUDGET_S`` caps the sum). By default each runs in the mode
its budget entry names (``quick`` where the full run would not fit); ``--quick`` runs every one
quick, ``--full`` every one full with no time limit.

Timing comparisons: within one benchmark, timing rows (unit ``ms``, ``s``, ``us``) whose metric
names share a suffix of at least two words after a variant prefix (``calwatch_whole_time_per_frame`` /
``pupil_d2_time_per_frame``) were measured in the same run on the same input; the table prints
each against the group's first row as a ratio (``x``). Rows may also name their reference
explicitly with ``"ratio_to": "<metric>"``.

Results go to ``bench/results/latest.json`` with a description of the machine (CPU, cores,
memory, load average before and after, library versions, git commit).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

#: name -> (time budget in seconds, run quick by default). Measured on the busy 2-core machine
#: (load average 11-14): render full 103 s, detection full 75 s, drift full 273 s, handeye
#: quick 104 s, recalibration quick 123 s, ingest quick > 60 s. A run also stops starting
#: benchmarks, and shortens the last one's budget, at ``TOTAL_BUDGET_S``.
BUDGETS: dict[str, tuple[float, bool]] = {
    "alerts": (60.0, False),
    "cli": (60.0, True),
    "detection": (120.0, False),
    "drift": (90.0, True),
    "fleet": (150.0, False),
    "handeye": (150.0, True),
    "hardening": (90.0, False),
    "ingest": (150.0, True),
    "intrinsics_mrcal": (150.0, True),
    "memory": (90.0, False),
    "recalibration": (200.0, True),
    "render": (90.0, True),
    "robot": (60.0, False),
    # quick: 5 minutes of the 6-camera rig (+ start-up, render, drain); full: the hour
    "soak": (450.0, True),
    "stereo": (150.0, True),
}
#: the whole run's limit (issue 9: under 15 minutes), kept a minute clear of it
TOTAL_BUDGET_S = 840.0
DEFAULT_BUDGET = (60.0, True)
TIME_UNITS = {"ms": 1e-3, "s": 1.0, "us": 1e-6}


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=10,
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _machine() -> dict[str, Any]:
    import cv2
    import numpy
    import psutil

    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "memory_gib": round(psutil.virtual_memory().total / 2**30, 1),
        "opencv": cv2.__version__,
        "numpy": numpy.__version__,
        "git_commit": _git_commit(),
        "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def _one(name: str, quick: bool, out: Path) -> int:
    """Worker: run one benchmark in this process and write its rows to ``out``."""
    module = importlib.import_module(f"bench.bench_{name}")
    rows = module.run(quick=quick)
    out.write_text(json.dumps(rows, default=float))
    return 0


def _run_isolated(name: str, quick: bool, budget_s: float | None) -> tuple[list[dict], str]:
    """Rows of one benchmark run in a child process, and its status (ok / timeout / failed)."""
    with tempfile.TemporaryDirectory(prefix=f"bench-{name}-") as tmp:
        out = Path(tmp) / "rows.json"
        cmd = [sys.executable, "-m", "bench", "--one", name, "--out", str(out)]
        if quick:
            cmd.append("--quick")
        proc = subprocess.Popen(cmd, cwd=ROOT, start_new_session=True)
        try:
            rc = proc.wait(timeout=budget_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            return [], f"timeout after {budget_s:.0f} s"
        if rc != 0 or not out.exists():
            return [], f"failed (exit {rc})"
        return list(json.loads(out.read_text())), "ok"


def _suffix_groups(rows: list[dict]) -> list[tuple[dict, dict]]:
    """(row, reference) pairs of same-run timing comparisons (see the module docstring)."""
    pairs: list[tuple[dict, dict]] = []
    by_bench: dict[str, list[dict]] = {}
    for r in rows:
        by_bench.setdefault(r["benchmark"], []).append(r)
    for group in by_bench.values():
        metrics = {r["metric"]: r for r in group}
        explicit = set()
        for r in group:
            ref = metrics.get(r.get("ratio_to", ""))
            if ref is not None:
                pairs.append((r, ref))
                explicit.add(r["metric"])
        timing = [
            r
            for r in group
            if r.get("unit") in TIME_UNITS
            and isinstance(r.get("value"), int | float)
            and r["metric"] not in explicit
        ]
        seen: set[str] = set()
        for r in timing:
            if r["metric"] in seen:
                continue
            parts = r["metric"].split("_")
            for i in range(1, len(parts)):
                suffix = "_" + "_".join(parts[i:])
                members = [x for x in timing if x["metric"].endswith(suffix)]
                if len(members) >= 2 and len(parts) - i >= 2:
                    ref = members[0]
                    for m in members[1:]:
                        if m["metric"] not in seen:
                            pairs.append((m, ref))
                    seen.update(x["metric"] for x in members)
                    break
    return pairs


def _ratio(row: dict, ref: dict) -> float | None:
    a = float(row["value"]) * TIME_UNITS.get(row.get("unit", ""), 1.0)
    b = float(ref["value"]) * TIME_UNITS.get(ref.get("unit", ""), 1.0)
    return a / b if b > 0 else None


def _fmt(v: Any) -> str:
    if isinstance(v, bool) or not isinstance(v, int | float):
        return f"{v!s:>12}"
    return f"{v:12.4g}" if isinstance(v, float) else f"{v:>12}"


def _print_table(rows: list[dict], ratios: list[dict], runs: list[dict]) -> None:
    width = max((len(f"{r['benchmark']}: {r['metric']}") for r in rows + ratios), default=20)
    width = max(width, 20)
    print(f"{'benchmark: metric':<{width}}  {'value':>12}  {'unit':<6}  note")
    print("-" * (width + 40))
    last = None
    for r in rows:
        if last is not None and r["benchmark"] != last:
            print()
        last = r["benchmark"]
        label = f"{r['benchmark']}: {r['metric']}"
        print(f"{label:<{width}}  {_fmt(r['value'])}  {r.get('unit', ''):<6}  {r.get('note', '')}")
    if ratios:
        print()
        print("same-run timing ratios (slower or faster than the group's first row)")
        print("-" * (width + 40))
        for q in ratios:
            label = f"{q['benchmark']}: {q['metric']}"
            print(f"{label:<{width}}  {_fmt(q['value'])}  {'x':<6}  {q['note']}")
    print()
    print("runs")
    print("-" * (width + 40))
    for run in runs:
        print(
            f"{run['name']:<{width}}  {run['seconds']:12.1f}  {'s':<6}  "
            f"{run['mode']}, budget {run['budget_s']:.0f} s: {run['status']}"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    parser.add_argument("names", nargs="*", help="benchmarks to run (default: all)")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true", help="every benchmark in its quick mode")
    mode.add_argument("--full", action="store_true", help="every benchmark full, no time limit")
    parser.add_argument("--one", help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.one:
        return _one(args.one, args.quick, args.out)
    import psutil

    available = sorted(p.stem.removeprefix("bench_") for p in HERE.glob("bench_*.py"))
    names = args.names or available
    unknown = sorted(set(names) - set(available))
    if unknown:
        print(f"unknown benchmark(s) {unknown}; available: {available}", file=sys.stderr)
        return 2
    machine = _machine()
    machine["load_average_before"] = [round(x, 2) for x in os.getloadavg()]
    machine["cpu_busy_percent_before"] = psutil.cpu_percent(interval=1.0)
    rows: list[dict[str, Any]] = []
    runs: list[dict[str, Any]] = []
    t_all = time.perf_counter()
    for name in names:
        budget_s, quick_default = BUDGETS.get(name, DEFAULT_BUDGET)
        quick = args.quick or (quick_default and not args.full)
        left_s = TOTAL_BUDGET_S - (time.perf_counter() - t_all)
        limit = None if args.full else min(budget_s, left_s)
        if limit is not None and limit < 10.0:
            runs.append(
                {
                    "name": name,
                    "mode": "quick" if quick else "full",
                    "budget_s": budget_s,
                    "seconds": 0.0,
                    "status": f"not run: the whole run's {TOTAL_BUDGET_S:.0f} s were used",
                    "figures": 0,
                }
            )
            continue
        print(f"== {name} ({'quick' if quick else 'full'}) ...", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        got, status = _run_isolated(name, quick, limit)
        dt = time.perf_counter() - t0
        rows.extend(got)
        runs.append(
            {
                "name": name,
                "mode": "quick" if quick else "full",
                "budget_s": budget_s,
                "seconds": round(dt, 1),
                "status": status,
                "figures": len(got),
            }
        )
        print(f"   {name}: {len(got)} figures in {dt:.1f} s ({status})", file=sys.stderr)
    ratios = []
    for row, ref in _suffix_groups(rows):
        q = _ratio(row, ref)
        if q is not None:
            ratios.append(
                {
                    "benchmark": row["benchmark"],
                    "metric": f"{row['metric']} / {ref['metric']}",
                    "value": round(q, 3),
                    "unit": "x",
                    "note": f"{row['value']:.4g} {row['unit']} vs {ref['value']:.4g} {ref['unit']}",
                }
            )
    machine["load_average_after"] = [round(x, 2) for x in os.getloadavg()]
    machine["total_seconds"] = round(time.perf_counter() - t_all, 1)
    _print_table(rows, ratios, runs)
    print(
        f"\nmachine: {machine['cpu']}, {machine['cpu_count']} cores, {machine['memory_gib']} GiB; "
        f"load average {machine['load_average_before']} before, "
        f"{machine['load_average_after']} after; {machine['total_seconds']} s in all"
    )
    out = HERE / "results" / "latest.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(
        json.dumps(
            {"machine": machine, "runs": runs, "rows": rows, "ratios": ratios},
            indent=2,
            default=float,
        )
    )
    print(f"written {out}", file=sys.stderr)
    failed = [r["name"] for r in runs if r["status"] != "ok"]
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
