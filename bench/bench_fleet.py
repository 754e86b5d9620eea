"""Fleet load: 13 rigs x 3 cameras at their monitoring rate (5 Hz) against one PostgreSQL.

One ``calwatch serve`` process (a real uvicorn server, its detection pool at the machine's
cores) on a fresh database of the local PostgreSQL server (127.0.0.1:5432, or
``CALWATCH_TEST_PG``). 39 client threads, one per camera, each with its own HTTP connection,
post rendered 640x480 JPEG frames (quality 95, four 60 mm tags in view, ~60 KB) on an open-loop
schedule of 5 frames per second of robot time each (195 frames/s offered), for 60 s (15 s
quick). A 429 is retried after its Retry-After, as the client library does; the frame's
acknowledgement latency is from its first send to its 202. The load generator shares the
2-core machine with the daemon (and with whatever else runs).

Printed: frames offered and acknowledged, acknowledgements per second, the 50th/99th
percentile and maximum acknowledgement latency, the share of sends answered 429, other errors
(any 5xx is a failure), how far the senders fell behind their schedule, and the detection
throughput (frames the pool processed per second, counted from the database) with the backlog
left when the load stopped.
"""

from __future__ import annotations

import json
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "reliability"))

import rel_helpers as rh

N_RIGS = 13
RATE_HZ = 5.0
NAME = "fleet"
#: a frame still answered 429 this long after the load's end is given up
GRACE_S = 5.0


@dataclass
class LoadResult:
    duration_s: float
    offered: int = 0
    acked: int = 0
    retries_429: int = 0
    sends: int = 0
    errors: dict[int, int] = field(default_factory=dict)
    latencies_s: list[float] = field(default_factory=list)
    answer_s: list[float] = field(default_factory=list)
    dropped: int = 0
    gave_up: int = 0
    wall_s: float = 0.0
    max_lag_s: float = 0.0
    processed_during: int = 0
    backlog_after: int = 0
    rss_peak_bytes: int = 0
    rss_idle_bytes: int = 0
    rss_samples: int = 0


def _jpegs() -> dict[str, list[bytes]]:
    pngs = rh.rendered_pngs(n=5)
    out: dict[str, list[bytes]] = {}
    for cam, frames in pngs.items():
        out[cam] = []
        for png in frames:
            img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
            assert ok
            out[cam].append(bytes(buf.tobytes()))
    return out


def _frame_counts(db_url: str) -> dict[str, int]:
    from sqlalchemy import create_engine, text

    eng = create_engine(db_url)
    try:
        with eng.connect() as c:
            rows = c.execute(text("SELECT status, count(*) FROM frames GROUP BY status")).all()
        return {str(s): int(n) for s, n in rows}
    finally:
        eng.dispose()


def run_load(
    duration_s: float,
    *,
    n_rigs: int = N_RIGS,
    rate_hz: float = RATE_HZ,
    sample_rss: bool = False,
    log: Callable[[str], None] = lambda m: print(m, file=sys.stderr, flush=True),
) -> LoadResult | str:
    """Run the fleet load once; the result, or why it could not run."""
    if not rh.pg_available():
        return f"PostgreSQL does not answer at {rh.PG_ADMIN_URL}"
    images = _jpegs()
    db_url = rh.create_pg_database("calwatch_bench")
    res = LoadResult(duration_s=duration_s)
    try:
        with tempfile.TemporaryDirectory(prefix="bench-fleet-") as tmp_s:
            tmp = Path(tmp_s)
            cfg = rh.write_config(
                tmp / "fleet.yaml",
                rh.fleet_config(db_url, tmp / "spool", n_rigs=n_rigs, sample_hz=rate_hz),
            )
            server = rh.Server(cfg, tmp / "serve.log")
            try:
                _run(server, db_url, images, res, n_rigs, rate_hz, sample_rss, log)
            finally:
                server.stop()
    finally:
        rh.drop_pg_database(db_url)
    return res


def _run(
    server: rh.Server,
    db_url: str,
    images: dict[str, list[bytes]],
    res: LoadResult,
    n_rigs: int,
    rate_hz: float,
    sample_rss: bool,
    log: Callable[[str], None],
) -> None:
    import psutil

    rigs = rh.rig_ids(n_rigs)
    body = rh.calibration_body()
    for rig in rigs:
        r = server.request("POST", f"/v1/rigs/{rig}/calibrations?activate=true", "admin", json=body)
        if r.status_code != 201:
            raise RuntimeError(f"import into {rig}: {r.status_code} {r.text[:200]}")
    proc = psutil.Process(server.proc.pid)
    res.rss_idle_bytes = proc.memory_info().rss
    stop = threading.Event()
    lock = threading.Lock()
    t_start = time.monotonic() + 1.0
    t_end = t_start + res.duration_s
    period = 1.0 / rate_hz
    streams = [(rig, cam, role) for rig in rigs for cam, role in rh.CAMERAS]

    def sender(k: int, rig: str, cam: str, role: str) -> None:
        frames = images["fixed" if role == "fixed" else "wrist"]
        offset = period * k / len(streams)  # spread the streams over a period
        lat: list[float] = []
        errs: dict[int, int] = {}
        offered = acked = retries = sends = dropped = gave_up = 0
        answer: list[float] = []
        n_due = int(np.ceil((res.duration_s - offset) / period))
        max_lag = 0.0
        with httpx.Client(base_url=server.url, timeout=60.0, trust_env=False) as c:
            i = 0
            while True:
                due = t_start + offset + i * period
                now = time.monotonic()
                if due >= t_end or now >= t_end:
                    dropped += max(0, n_due - i)
                    break
                if due > now:
                    stop.wait(due - now)
                elif now - due > period:  # a camera does not wait: skip to the current frame
                    i += 1
                    dropped += 1
                    continue
                max_lag = max(max_lag, time.monotonic() - due)
                meta = {
                    "camera_id": cam,
                    "timestamp": rh.T0 + offset + i * period,
                    "frame_id": f"{cam}-{i}",
                }
                files = {
                    "meta": (None, json.dumps(meta).encode(), "application/json"),
                    "image": ("f.jpg", frames[i % len(frames)], "image/jpeg"),
                }
                offered += 1
                t0 = time.perf_counter()
                while True:
                    sends += 1
                    t1 = time.perf_counter()
                    r = c.post(f"/v1/rigs/{rig}/frames", files=files, headers=rh.auth("ingest"))
                    answer.append(time.perf_counter() - t1)
                    if r.status_code != 429 or time.monotonic() > t_end + GRACE_S:
                        break
                    retries += 1
                    stop.wait(min(float(r.headers.get("retry-after", "1")), 2.0))
                if r.status_code == 202:
                    acked += 1
                    lat.append(time.perf_counter() - t0)
                elif r.status_code == 429:
                    gave_up += 1
                else:
                    errs[r.status_code] = errs.get(r.status_code, 0) + 1
                i += 1
        with lock:
            res.latencies_s.extend(lat)
            res.answer_s.extend(answer)
            res.dropped += dropped
            res.gave_up += gave_up
            res.offered += offered
            res.acked += acked
            res.retries_429 += retries
            res.sends += sends
            res.max_lag_s = max(res.max_lag_s, max_lag)
            for code, n in errs.items():
                res.errors[code] = res.errors.get(code, 0) + n

    threads = [
        threading.Thread(target=sender, args=(k, *s), daemon=True) for k, s in enumerate(streams)
    ]
    log(f"   fleet: {len(streams)} streams at {rate_hz:g} Hz for {res.duration_s:g} s")
    before = _frame_counts(db_url).get("processed", 0)
    for t in threads:
        t.start()
    peak = 0
    while any(t.is_alive() for t in threads):
        if sample_rss:
            try:
                peak = max(peak, proc.memory_info().rss)
                res.rss_samples += 1
            except psutil.Error:
                pass
        stop.wait(0.2)
    for t in threads:
        t.join()
    res.wall_s = time.monotonic() - t_start
    counts = _frame_counts(db_url)
    res.processed_during = counts.get("processed", 0) - before
    res.backlog_after = counts.get("queued", 0)
    res.rss_peak_bytes = max(peak, proc.memory_info().rss)


def _pct(xs: list[float], q: float) -> float:
    if not xs:
        return float("nan")
    return float(np.percentile(np.asarray(xs), q))


def run(quick: bool = False) -> list[dict[str, Any]]:
    duration = 15.0 if quick else 60.0
    got = run_load(duration)
    if isinstance(got, str):
        return [
            {"benchmark": NAME, "metric": "skipped", "value": 0, "unit": "", "note": got},
        ]
    r = got
    lat_ms = [x * 1000 for x in r.latencies_s]
    ans_ms = [x * 1000 for x in r.answer_s]
    offered_rate = N_RIGS * len(rh.CAMERAS) * RATE_HZ
    note = f"{N_RIGS} rigs x {len(rh.CAMERAS)} cameras x {RATE_HZ:g} Hz, {duration:g} s, 1 daemon"
    five = sum(n for code, n in r.errors.items() if code >= 500)
    wall = max(r.wall_s, duration)
    rows = [
        ("frames_due", r.offered + r.dropped, "frames", f"{offered_rate:g}/s; {note}"),
        ("frames_sent", r.offered, "frames", "the rest skipped by senders behind schedule"),
        ("frames_acknowledged", r.acked, "frames", "202 queued"),
        ("ack_rate", round(r.acked / wall, 1), "1/s", f"acknowledged per second over {wall:.1f} s"),
        ("ack_latency_p50", round(_pct(lat_ms, 50), 1), "ms", "first send to 202, incl. retries"),
        ("ack_latency_p99", round(_pct(lat_ms, 99), 1), "ms", "first send to 202, incl. retries"),
        ("ack_latency_max", round(max(lat_ms, default=float("nan")), 1), "ms", ""),
        ("answer_latency_p99", round(_pct(ans_ms, 99), 1), "ms", "one request to its answer"),
        (
            "share_of_sends_429",
            round(r.retries_429 / max(r.sends, 1), 3),
            "",
            f"{r.retries_429} of {r.sends} sends; {r.gave_up} frames still 429 at the end",
        ),
        ("errors_5xx", five, "", f"other answers: {dict(sorted(r.errors.items())) or 'none'}"),
        ("sender_max_lag", round(r.max_lag_s, 2), "s", "latest send behind its schedule"),
        (
            "detection_throughput",
            round(r.processed_during / wall, 1),
            "1/s",
            f"frames processed during the load; {r.backlog_after} still queued at its end",
        ),
    ]
    if r.rss_samples:
        rows.append(("daemon_rss_peak", round(r.rss_peak_bytes / 2**20, 1), "MiB", ""))
    return [
        {"benchmark": NAME, "metric": m, "value": v, "unit": u, "note": n} for m, v, u, n in rows
    ]


if __name__ == "__main__":
    for row in run(quick="--quick" in sys.argv):
        print(row)
