"""``python -m bench [NAME ...] [--quick]``: run benchmarks, print one table, write results.

Each module ``bench/bench_<name>.py`` defines ``run(quick: bool = False) -> list[dict]``, one
dict per measured figure: ``{"benchmark", "metric", "value", "unit", "note"?}``. Results go to
``bench/results/latest.json`` with a description of the machine.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent


def _machine() -> dict[str, Any]:
    import cv2
    import numpy

    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "processor": platform.processor() or platform.machine(),
        "opencv": cv2.__version__,
        "numpy": numpy.__version__,
        "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    parser.add_argument("names", nargs="*", help="benchmarks to run (default: all)")
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = parser.parse_args(argv)
    available = sorted(p.stem.removeprefix("bench_") for p in HERE.glob("bench_*.py"))
    names = args.names or available
    unknown = sorted(set(names) - set(available))
    if unknown:
        print(f"unknown benchmark(s) {unknown}; available: {available}", file=sys.stderr)
        return 2
    rows: list[dict[str, Any]] = []
    for name in names:
        t0 = time.perf_counter()
        module = importlib.import_module(f"bench.bench_{name}")
        print(f"== {name} ...", file=sys.stderr, flush=True)
        got = module.run(quick=args.quick)
        rows.extend(got)
        print(f"   {name}: {len(got)} figures in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    width = max((len(f"{r['benchmark']}: {r['metric']}") for r in rows), default=10)
    print(f"{'benchmark: metric':<{width}}  {'value':>12}  unit    note")
    for r in rows:
        label = f"{r['benchmark']}: {r['metric']}"
        v = r["value"]
        vs = f"{v:12.4g}" if isinstance(v, float) else f"{v!s:>12}"
        print(f"{label:<{width}}  {vs}  {r.get('unit', ''):<6}  {r.get('note', '')}")
    out = HERE / "results" / "latest.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"machine": _machine(), "rows": rows}, indent=2))
    print(f"written {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
