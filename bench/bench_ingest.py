"""Ingest rate through HTTP and episode analysis latency (issue 5, acceptance 5).

The daemon runs as its own process (``calwatch serve``, or the API alone), on SQLite; 4 client
threads in this process, each with its keep-alive connection, post 720p PNGs as a capture
worker does (``episode_id`` and ``frame_id`` in ``meta``) and count the 202s.

- ``spool_write_fsync``: the durable write of one 720p PNG (temp file, fsync, rename, dir fsync).
- ``acked_frames_per_s_every_frame_spooled``: one camera, every frame taken for analysis
  (``sample_hz`` high), so every frame is written to the spool and its row committed before its
  202; the API alone (no detection pool). Target: 200 frames/s.
- ``acked_frames_per_s_6cam_30fps_rig``: a 6-camera rig (2 wrist, 4 fixed, all 1280x720) at 30
  FPS of robot time and ``sample_hz`` 5, as fast as answered, with ``calwatch serve`` detecting
  the sampled frames on the same cores. Target: 200 frames/s (the issue's 6 cameras at 30 FPS).
- ``rig_6cam_30fps_real_time_backlog``: the same rig sending at its real 180 frames/s: the
  frames left undetected when sending stops (0: detection keeps up), with the p99 latency.
- ``acked_frames_per_s_every_frame_spooled_and_detected``: one wrist camera with every frame
  queued for (whole-frame) detection: what detection on the same 2 cores bounds.
- ``analysis_latency``: one ended episode of the tabletop rig (3 cameras at 5 Hz, robot states
  at 100 Hz; 60 s in full mode, 6 s quick) rendered, ingested and detected, then the
  analysis alone timed: load detections and states, run the monitors, write metrics,
  references, verdict and alerts in one transaction. Target: under 1 s for 60 s.
Daemon CPU per frame (user + system, from /proc) is printed with each rate.
"""

from __future__ import annotations

import dataclasses
import json
import sqlite3
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import psutil

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "reliability"))

import rel_helpers as rh

from service.config import Settings, load_settings, nominal_cameras, nominal_tag_references
from service.daemon import build
from service.geometry import make_T
from service.sim import SimCamera, render_frame
from service.sim.scenarios import TABLETOP_CAMERAS, camera_model, tabletop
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


#: A 6-camera rig of 720p cameras (as DROID's three stereo cameras give six streams): the
#: tabletop rig's wrist, overhead and side mounts, each with a twin 6 cm along its x axis.
RIG6 = [
    ("wrist", "wrist"),
    ("wrist-r", "wrist"),
    ("overhead", "overhead"),
    ("overhead-r", "overhead"),
    ("side", "side"),
    ("side-r", "side"),
]


def _rig6(n_frames: int) -> tuple[list[dict[str, Any]], dict[str, list[bytes]]]:
    """The config entries of RIG6's cameras and ``n_frames`` PNGs of each, rendered along the
    tabletop motion (ideal lenses: the nominal calibration is the truth, so the fixed
    cameras' tags are where the pinned calibration predicts them)."""
    nominal = {c.camera_id: c for c in TABLETOP_CAMERAS}
    sc = tabletop(seed=0, duration_s=10.0)
    entries, sims = [], []
    for cid, src in RIG6:
        n = nominal[src]
        T = (
            n.T_parent_camera @ make_T(np.eye(3), [0.06, 0.0, 0.0])
            if cid != src
            else n.T_parent_camera
        )
        entries.append(
            {
                "id": cid,
                "role": "wrist" if n.parent == "ee" else "fixed",
                "width": 1280,
                "height": 720,
                "model": n.model,
                "nominal": {"hfov_deg": n.hfov_deg, "T_parent_camera": {"matrix": T.tolist()}},
            }
        )
        model = camera_model(n.model, 1280, 720, n.hfov_deg, ideal=True)
        sims.append(SimCamera(camera_id=cid, model=model, parent=n.parent, T_parent_camera=T))
    scene = dataclasses.replace(sc.scene, cameras=tuple(sims))
    rng = np.random.default_rng(0)
    pngs: dict[str, list[bytes]] = {cid: [] for cid, _ in RIG6}
    for k in range(n_frames):
        t = 0.5 * k
        for cid, _ in RIG6:
            img = render_frame(scene, cid, sc.trajectory.pose(t), t, rng)
            pngs[cid].append(cv2.imencode(".png", img)[1].tobytes())
    return entries, pngs


def _spool(pngs: list[bytes], n: int) -> list[dict[str, Any]]:
    """The durable write of one PNG, ``n`` times."""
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


#: ``calwatch serve`` minus its lifespan: the API and the durable ingest path without the
#: detection pool and the scheduler (the baseline of the ingest path alone).
_API_ONLY = (
    "import os, sys\n"
    "from service.daemon.composition import build_from_file, serve\n"
    "serve(build_from_file(sys.argv[1], os.environ), port=int(sys.argv[3]), lifespan=False)\n"
)


def _config(tmp: Path, cameras: list[dict[str, Any]], *, sample_hz: float) -> Path:
    """The example rig with ``cameras`` (config entries) on SQLite under ``tmp``."""
    import yaml

    doc = yaml.safe_load(EXAMPLE.read_text())
    rig = doc["rigs"][0]
    rig["cameras"] = cameras
    rig["robot"] = {"adapter": "none"}
    rig["monitoring"] = {"sample_hz": sample_hz}
    doc.update(
        database_url=f"sqlite:///{tmp}/bench.db",
        spool_dir=str(tmp / "spool"),
        ingest={"queue_size": 100_000, "min_free_bytes": 0},
    )
    path = tmp / "bench.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _server(config: Path, *, detection: bool) -> rh.Server:
    """``calwatch serve`` on a free port, or (``detection`` False) the API alone."""
    api_only = [sys.executable, "-c", _API_ONLY, str(config)]
    return rh.Server(config, config.with_suffix(".log"), command=None if detection else api_only)


def _cpu_s(server: rh.Server) -> tuple[float, float]:
    """User and system CPU seconds of the daemon so far."""
    t = psutil.Process(server.proc.pid).cpu_times()
    return float(t.user), float(t.system)


def _http_rate(
    cameras: list[dict[str, Any]],
    pngs: dict[str, list[bytes]],
    per_client: int,
    *,
    sample_hz: float,
    detection: bool,
    paced_fps: float | None = None,
) -> dict[str, Any]:
    """4 client threads (each a keep-alive connection, as a capture worker holds) post frames
    of ``cameras`` in turn at 30 FPS of robot time, with ``episode_id`` and ``frame_id`` as
    the capture worker sends them, as fast as they are answered, or (``paced_fps``) each
    frame at its time on the rig's schedule, as cameras deliver them."""
    ids = [c["id"] for c in cameras]
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        server = _server(_config(tmp, cameras, sample_hz=sample_hz), detection=detection)
        try:
            http = httpx.Client(base_url=server.url, timeout=60, trust_env=False)
            settings = load_settings(tmp / "bench.yaml", {})
            rig = settings.rigs[0]
            body = {
                "cameras": [c.to_json() for c in nominal_cameras(rig)],
                "tag_references": [t.to_json() for t in nominal_tag_references(rig)],
            }
            r = http.post("/v1/rigs/arm-1/calibrations?activate=true", json=body, headers=ADMIN)
            assert r.status_code == 201, r.text
            r = http.post(
                "/v1/rigs/arm-1/episodes",
                json={"episode_id": "ep", "started_at": T0},
                headers=INGEST,
            )
            assert r.status_code == 201, r.text
            counts = {"queued": 0, "sampled_out": 0, "refused": 0}
            latencies: list[float] = []
            lock = threading.Lock()
            start = [0.0]
            # made before the clock starts: each loads the CA bundle (~0.2 s of CPU), not ingest
            https = [httpx.Client(timeout=60, trust_env=False) for _ in range(4)]

            def client(c: int) -> None:
                with https[c] as h:
                    for k in range(per_client):
                        n = k * 4 + c  # the n-th frame of the rig: camera n % len, 30 FPS each
                        cam = ids[n % len(ids)]
                        t = T0 + (n // len(ids)) / 30.0
                        meta = {
                            "camera_id": cam,
                            "timestamp": t,
                            "episode_id": "ep",
                            "frame_id": f"ep:{cam}:{n}",
                        }
                        if paced_fps is not None:
                            time.sleep(max(0.0, start[0] + n / paced_fps - time.perf_counter()))
                        sent = time.perf_counter()
                        r = h.post(
                            f"{server.url}/v1/rigs/arm-1/frames",
                            headers=INGEST,
                            files={
                                "meta": (None, json.dumps(meta).encode(), "application/json"),
                                "image": ("f.png", pngs[cam][n % len(pngs[cam])], "image/png"),
                            },
                        )
                        key = r.json()["status"] if r.status_code == 202 else "refused"
                        with lock:
                            counts[key] += 1
                            latencies.append(time.perf_counter() - sent)

            cpu0 = _cpu_s(server)
            t0 = start[0] = time.perf_counter()
            with ThreadPoolExecutor(4) as pool:
                list(pool.map(client, range(4)))
            dt = time.perf_counter() - t0
            cpu1 = _cpu_s(server)
            user, system = cpu1[0] - cpu0[0], cpu1[1] - cpu0[1]
            acked = counts["queued"] + counts["sampled_out"]
            processed = 0
            if detection:
                with sqlite3.connect(tmp / "bench.db") as con:
                    (processed,) = con.execute(
                        "SELECT count(*) FROM frames WHERE status != 'queued'"
                    ).fetchone()
            http.close()
        finally:
            server.stop()
    return {
        "rate": acked / dt,
        "queued_rate": counts["queued"] / dt,
        "acked": acked,
        "server_cpu_ms": 1000 * (user + system) / max(acked, 1),
        "server_sys_ms": 1000 * system / max(acked, 1),
        "processed": processed,
        "detected_per_s": processed / dt,
        "p99_latency_ms": 1000 * float(np.percentile(latencies, 99)),
        **counts,
    }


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
    entries, pngs = _rig6(2 if quick else 6)
    rows = _spool(pngs["wrist"], 20 if quick else 200)
    per_client = 40 if quick else 250
    size_kb = np.mean([len(p) for ps in pngs.values() for p in ps]) / 1024
    wrist = [e for e in entries if e["id"] == "wrist"]
    idle = _http_rate(wrist, pngs, per_client, sample_hz=1000.0, detection=False)
    rows.append(
        _row(
            "acked_frames_per_s_every_frame_spooled",
            idle["rate"],
            "frames/s",
            f"4 clients, 720p PNG, SQLite, every frame written to the spool, API only (no "
            f"detection pool); {idle['acked']} acked, {idle['refused']} refused; daemon CPU "
            f"{idle['server_cpu_ms']:.1f} ms/frame ({idle['server_sys_ms']:.1f} system); "
            "target 200",
        )
    )
    rig = _http_rate(entries, pngs, per_client, sample_hz=5.0, detection=True)
    rows.append(
        _row(
            "acked_frames_per_s_6cam_30fps_rig",
            rig["rate"],
            "frames/s",
            f"the 6-camera 720p rig at 30 FPS (2 wrist, 4 fixed; PNGs {size_kb:.0f} KB), "
            f"sample_hz 5, calwatch serve with its detection pool on the same cores: "
            f"{rig['queued']} queued ({rig['queued_rate']:.0f}/s, each spooled and committed) + "
            f"{rig['sampled_out']} sampled out, {rig['refused']} "
            f"refused, {rig['processed']} detected meanwhile; daemon CPU "
            f"{rig['server_cpu_ms']:.1f} ms/frame; target 200",
        )
    )
    seconds = 4 if quick else 20
    paced = _http_rate(
        entries, pngs, 180 * seconds // 4, sample_hz=5.0, detection=True, paced_fps=180.0
    )
    rows.append(
        _row(
            "rig_6cam_30fps_real_time_backlog",
            paced["queued"] - paced["processed"],
            "frames",
            f"the same rig sending at its real rate (180 frames/s) for {seconds} s: "
            f"{paced['rate']:.0f} acked/s, p99 acknowledgement {paced['p99_latency_ms']:.0f} "
            f"ms, {paced['refused']} refused; {paced['queued']} queued for detection, "
            f"{paced['processed']} detected ({paced['detected_per_s']:.1f}/s, the rig needs "
            "30/s): the backlog left when the sending stopped",
        )
    )
    busy = _http_rate(wrist, pngs, per_client, sample_hz=1000.0, detection=True)
    rows.append(
        _row(
            "acked_frames_per_s_every_frame_spooled_and_detected",
            busy["rate"],
            "frames/s",
            f"the wrist camera alone, every frame queued for detection, calwatch serve "
            f"({busy['processed']} detected meanwhile, whole-frame AprilTag search); "
            f"daemon CPU {busy['server_cpu_ms']:.1f} ms/frame: detection, not ingest, "
            "bounds this",
        )
    )
    rows += _analysis(6.0 if quick else 60.0)
    return rows


if __name__ == "__main__":
    for r in run(quick=True):
        print(r)
