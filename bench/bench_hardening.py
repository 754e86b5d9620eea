"""Issue 14's numbers: anonymous 150 MB bodies and 8192x8192 PNG bombs against ``calwatch serve``.

One real daemon (SQLite, the reliability tests' 640x480 rig). Four anonymous POSTs of 150 MB
each to ``/v1/rigs/rig-01/episodes`` (JSON) and to ``.../robot-states``, sent over a raw socket
that stops as soon as the answer comes: the time from the end of the request head to the
answer, and the daemon's RSS growth (psutil). Eight frames, each a 391 KB all-zero 16-bit colour
PNG of 8192x8192 (402 MB decoded), sent for a 640x480 camera with an ingest token: the answers
and the RSS growth. Acceptance (issue 14): 401 within 0.2 s each, under 50 MB growth, the bombs
422 ``image_size_mismatch`` with memory flat.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "reliability"))
sys.path.insert(0, str(ROOT / "tests" / "api"))

import hardening_helpers as hh  # noqa: E402
import rel_helpers as rh  # noqa: E402

NAME = "hardening"
RIG = "rig-01"


def _row(metric: str, value: float, unit: str, note: str) -> dict[str, Any]:
    return {"benchmark": NAME, "metric": metric, "value": value, "unit": unit, "note": note}


def run(quick: bool = False) -> list[dict[str, Any]]:
    n_posts = 4
    size = 150 * 2**20
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bench-hardening-") as tmp_dir:
        tmp = Path(tmp_dir)
        doc = rh.fleet_config(f"sqlite:///{tmp}/calwatch.db", tmp / "spool")
        cfg = rh.write_config(tmp / "calwatch.yaml", doc)
        srv = rh.Server(cfg, tmp / "serve.log")
        try:
            r = srv.request(
                "POST", f"/v1/rigs/{RIG}/calibrations?activate=true", "admin",
                json=rh.calibration_body(),
            )  # fmt: skip
            assert r.status_code == 201, r.text
            for route in ("episodes", "robot-states"):
                got = hh.anonymous_posts(
                    "127.0.0.1", srv.port, srv.proc.pid, f"/v1/rigs/{RIG}/{route}",
                    n=n_posts, size=size,
                )  # fmt: skip
                statuses = ",".join(str(s) for s in got.statuses)
                note = f"{n_posts} anonymous POSTs of 150 MB to {route}; answers {statuses}"
                rows.append(
                    _row(f"anonymous_{route}_answer_max", round(max(got.seconds), 4), "s", note)
                )
                rows.append(
                    _row(f"anonymous_{route}_rss_growth", round(got.growth_mib, 1), "MiB", note)
                )
            bombs, codes = hh.bomb_posts(
                srv.url, srv.proc.pid, RIG, "fixed-a", rh.TOKENS["ingest"], n=8, t0=rh.T0
            )
            note = (
                f"8 PNG bombs (8192x8192 16-bit, {len(hh.png_bomb()) // 1024} KiB each) for a "
                f"640x480 camera; answers {sorted(set(bombs.statuses))} {sorted(set(codes))}"
            )
            rows.append(_row("png_bomb_answer_max", round(max(bombs.seconds), 4), "s", note))
            rows.append(_row("png_bomb_rss_growth", round(bombs.growth_mib, 1), "MiB", note))
            rows.append(
                _row("daemon_rss_before", round(got.rss_before_bytes / 2**20, 1), "MiB", "idle")
            )
        finally:
            srv.stop()
    return rows


if __name__ == "__main__":
    for row in run(quick="--quick" in sys.argv):
        print(row)
