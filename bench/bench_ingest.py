"""Ingest rate through HTTP and episode analysis latency (issue 5, acceptance 5).

- ``spool_write_fsync``: the durable write of one 720p PNG (temp file, fsync, rename, dir fsync).
- ``acked_frames_per_s``: 4 concurrent HTTP clients (keep-alive) post 720p PNGs of the
  tabletop rig's wrist camera to a real uvicorn server on a SQLite database, every frame
  taken for analysis (``sample_hz`` high); once with the detection pool idle (no lifespan, the
  queue only fills) and once with it running on the same cores. Target: 200 frames/s.
- ``analysis_latency``: one ended episode of the tabletop rig (3 cameras at 5 Hz, robot states
  at 100 Hz; 60 s in full mode, 6 s quick) rendered, ingested and detected, then the
  analysis alone timed: load detections and states, run the monitors, write metrics,
  references, verdict and alerts in one transaction. Target: under 1 s for 60 s.
"""

from __future__ import annotations

import socket
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np

from service.config import Settings, load_settings, nominal_cameras, nominal_tag_references
from service.daemon import build
from service.sim import render_frame
from service.sim.scenarios import tabletop
from service.storage.spool import Spool

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "config" / "example.yaml"
INGEST = {"Authorization": "Bearer dev-ingest-token"}
ADMIN = {"Authorization": "Bearer dev-admin-token"}
T0 = 1_765_000_000.0


def _row(metric: str, value: float, unit: str, note: str = "") -> dict[str, Any]:
    return {"benchmark": "ingest", "metric": metric, "value": value, "unit": unit, "note": note}


def _settings(tmp: Path, *, sample_hz: float, queue_size: int = 512) -> Settings:
    s = load_settings(EXAMPLE, {})
    rig = s.rigs[0]
    rig = rig.model_copy(
        update={"monitoring": rig.monitoring.model_copy(update={"sample_hz": sample_hz})}
    )
    return s.model_copy(
        update={
            "database_url": f"sqlite:///{tmp}/bench.db",
            "spool_dir": str(tmp / "spool"),
            "rigs": [rig],
            "ingest": s.ingest.model_copy(update={"queue_size": queue_size, "min_free_bytes": 0}),
        }
    )


def _pngs(n: int) -> list[bytes]:
    sc = tabletop(seed=0, duration_s=10.0)
    rng = np.random.default_rng(0)
    out = []
    for k in range(n):
        t = 0.5 * k
        img = render_frame(sc.scene, "wrist", sc.trajectory.pose(t), t, rng)
        out.append(cv2.imencode(".png", img)[1].tobytes())
    return out


def _spool(pngs: list[bytes], n: int) -> list[dict[str, Any]]:
    with tempfile.TemporaryDirectory() as d:
        spool = Spool(d)
        times = []
        for k in range(n):
            t0 = time.perf_counter()
            spool.write("arm-1", "wrist", pngs[k % len(pngs)], "png")
            times.append(time.perf_counter() - t0)
    ms = 1000 * np.asarray(times)
    size_kb = np.mean([len(p) for p in pngs]) / 1024
    return [
        _row("spool_write_fsync_median", float(np.median(ms)), "ms", f"720p PNG, {size_kb:.0f} KB"),
        _row("spool_write_fsync_p95", float(np.percentile(ms, 95)), "ms", f"{n} writes"),
    ]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _http_rate(pngs: list[bytes], per_client: int, *, detect: bool) -> dict[str, Any]:
    import uvicorn

    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        daemon = build(_settings(tmp, sample_hz=1000.0, queue_size=100_000))
        port = _free_port()
        server = uvicorn.Server(
            uvicorn.Config(
                daemon.app,
                host="127.0.0.1",
                port=port,
                log_level="warning",
                lifespan="on" if detect else "off",
            )
        )
        th = threading.Thread(target=server.run, daemon=True)
        th.start()
        while not server.started:
            time.sleep(0.01)
        base = f"http://127.0.0.1:{port}/v1/rigs/arm-1/frames"
        refused = [0]

        # made before the clock starts: each loads the CA bundle (~0.2 s of CPU), not ingest
        https = [httpx.Client(timeout=60) for _ in range(4)]

        def client(c: int) -> int:
            ok = 0
            with https[c] as http:
                for k in range(per_client):
                    meta = f'{{"camera_id": "wrist", "timestamp": {T0 + c * 1000 + k * 0.04}}}'
                    r = http.post(
                        base,
                        headers=INGEST,
                        files={
                            "meta": (None, meta.encode(), "application/json"),
                            "image": ("f.png", pngs[(c + k) % len(pngs)], "image/png"),
                        },
                    )
                    if r.status_code == 202:
                        ok += 1
                    else:
                        refused[0] += 1
            return ok

        t0 = time.perf_counter()
        with ThreadPoolExecutor(4) as pool:
            acked = sum(pool.map(client, range(4)))
        dt = time.perf_counter() - t0
        processed = 0
        if detect and daemon.pipeline is not None:
            processed = acked - daemon.pipeline.pending
        server.should_exit = True
        th.join(30)
        daemon.close()
    return {"rate": acked / dt, "acked": acked, "refused": refused[0], "processed": processed}


def _analysis(duration_s: float) -> list[dict[str, Any]]:
    from fastapi.testclient import TestClient

    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        s = _settings(tmp, sample_hz=5.0, queue_size=100_000)
        daemon = build(s)
        rig = s.rigs[0]
        http = TestClient(daemon.app)  # no lifespan: frames are detected below, then analysed
        body = {
            "cameras": [c.to_json() for c in nominal_cameras(rig)],
            "tag_references": [t.to_json() for t in nominal_tag_references(rig)],
        }
        assert http.post("/v1/rigs/arm-1/calibrations?activate=true", json=body, headers=ADMIN)
        sc = tabletop(seed=0, duration_s=duration_s, ideal=True)
        http.post(
            "/v1/rigs/arm-1/episodes",
            json={"episode_id": "ep", "started_at": T0},
            headers=INGEST,
        )
        # FK first, as a robot streams it: detection then predicts the ee tag's place
        st = np.arange(-0.5, duration_s + 0.5, 0.01)
        for i in range(0, st.size, 10_000):
            chunk = st[i : i + 10_000]
            states = [
                {
                    "timestamp": T0 + float(t),
                    "T_base_ee": {"matrix": sc.trajectory.pose(float(t)).tolist()},
                }
                for t in chunk
            ]
            r = http.post("/v1/rigs/arm-1/robot-states", json={"states": states}, headers=INGEST)
            assert r.status_code == 202, r.text
        rng = np.random.default_rng(1)
        times = np.arange(0.0, duration_s, 0.2)
        for t in times:
            T = sc.trajectory.pose(float(t))
            for cam in ("wrist", "overhead", "side"):
                img = render_frame(sc.scene, cam, T, float(t), rng)
                r = http.post(
                    "/v1/rigs/arm-1/frames",
                    headers=INGEST,
                    files={
                        "meta": (
                            None,
                            f'{{"camera_id": "{cam}", "timestamp": {T0 + t}, "episode_id": "ep"}}',
                            "application/json",
                        ),
                        "image": ("f.png", cv2.imencode(".png", img)[1].tobytes(), "image/png"),
                    },
                )
                assert r.status_code == 202, r.text
        http.post(
            "/v1/rigs/arm-1/episodes/ep/end", json={"ended_at": T0 + duration_s}, headers=INGEST
        )
        pipe = daemon.pipeline
        assert pipe is not None
        with daemon.db.read() as uow:
            queued = uow.frames.queued()
            ep = uow.frames.episode("arm-1", "ep")
        assert ep is not None
        t_det = time.perf_counter()
        with ThreadPoolExecutor(pipe.n_workers) as pool:
            list(pool.map(pipe.process, queued))
        det_ms = 1000 * (time.perf_counter() - t_det) / max(len(queued), 1)
        t_an = time.perf_counter()
        verdict = pipe.analyzer.analyse(ep.pk)
        latency = time.perf_counter() - t_an
        daemon.close()
    return [
        _row(
            f"analysis_latency_{duration_s:.0f}s_3cam_5hz",
            latency,
            "s",
            f"{len(queued)} frames, {st.size} robot states, verdict {verdict}; target < 1 s "
            "for 60 s",
        ),
        _row(
            "detection_wall_time_per_frame",
            det_ms,
            "ms",
            f"{pipe.n_workers} threads over wrist 720p, overhead 1080p, side 1280x800",
        ),
    ]


def run(quick: bool = False) -> list[dict[str, Any]]:
    pngs = _pngs(2 if quick else 8)
    rows = _spool(pngs, 20 if quick else 200)
    per_client = 10 if quick else 100
    idle = _http_rate(pngs, per_client, detect=False)
    rows.append(
        _row(
            "acked_frames_per_s_detection_idle",
            idle["rate"],
            "frames/s",
            f"4 clients, 720p PNG, SQLite; {idle['acked']} acked, {idle['refused']} refused; "
            "target 200",
        )
    )
    busy = _http_rate(pngs, per_client, detect=True)
    rows.append(
        _row(
            "acked_frames_per_s_detection_running",
            busy["rate"],
            "frames/s",
            f"same, detection pool on the same cores ({busy['processed']} detected meanwhile)",
        )
    )
    rows += _analysis(6.0 if quick else 60.0)
    return rows


if __name__ == "__main__":
    for r in run(quick=True):
        print(r)
