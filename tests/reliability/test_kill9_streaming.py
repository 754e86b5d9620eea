"""``kill -9`` of a real ``calwatch serve`` while frames stream in and episodes are analysed.

Unlike ``tests/daemon/test_kill9.py`` (killed after the last acknowledgement, requests idle),
here three clients keep uploading: episodes start, get frames from two fixed cameras, end, and
are analysed while the next ones record. The process is killed with SIGKILL at a moment when
requests are in flight, at least one episode has been analysed and another waits for analysis
(queued frames or ``analyzing``), so the kill lands mid-ingest and mid-analysis. After a
restart on the same database and spool:

- every frame acknowledged ``queued`` is processed (none lost; an upload cut by the kill may or
  may not have a row: its client never heard 202, so it would resend it);
- every episode whose end was acknowledged is analysed exactly once: one metric per (camera,
  kind), its sample count that of the frames the database holds for it;
- the spool holds only files that rows reference (no orphan of a half-written upload).

Database: SQLite and PostgreSQL (``db_url``, tests/conftest.py; the PostgreSQL case skips with
the reason when the local server does not answer).
"""

from __future__ import annotations

import threading
from pathlib import Path

import httpx
import pytest
import rel_helpers as rh

FRAMES_PER_EPISODE = 6  # 3 per camera: fewer is insufficient_data
N_CLIENTS = 3
ANALYSED = ("ok", "flagged", "insufficient_data")


@pytest.mark.timeout(150)
def test_kill_9_mid_ingest_and_analysis_loses_nothing_acknowledged(
    db_url: str, tmp_path: Path
) -> None:
    pngs = rh.rendered_pngs(n=3)["fixed"]
    cfg = rh.write_config(
        tmp_path / "calwatch.yaml",
        rh.fleet_config(db_url, tmp_path / "spool", sample_hz=1000.0, ingest={"workers": 1}),
    )
    server = rh.Server(cfg, tmp_path / "serve.log")
    r = server.request(
        "POST", "/v1/rigs/rig-01/calibrations?activate=true", "admin", json=rh.calibration_body()
    )
    assert r.status_code == 201, r.text
    acked_frames: set[str] = set()
    ended: set[str] = set()
    bad: list[str] = []
    lock = threading.Lock()
    stop = threading.Event()

    def client(k: int) -> None:
        with httpx.Client(base_url=server.url, timeout=30.0, trust_env=False) as c:
            n = 0
            while not stop.is_set():
                eid = f"c{k}-e{n}"
                t0 = rh.T0 + 1000.0 * k + 10.0 * n
                try:
                    r = c.post(
                        "/v1/rigs/rig-01/episodes",
                        json={"episode_id": eid, "started_at": t0},
                        headers=rh.auth("ingest"),
                    )
                    if r.status_code != 201:
                        with lock:
                            bad.append(f"start {eid}: {r.status_code} {r.text[:200]}")
                        return
                    for f in range(FRAMES_PER_EPISODE):
                        cam = ("fixed-a", "fixed-b")[f % 2]
                        fid = f"{eid}-f{f}"
                        meta = {"camera_id": cam, "timestamp": t0 + 0.2 * f, "frame_id": fid}
                        meta["episode_id"] = eid
                        r, _ = rh.with_retry(
                            lambda m=meta, i=f: c.post(
                                "/v1/rigs/rig-01/frames",
                                files=rh.frame_files(m, pngs[i % len(pngs)]),
                                headers=rh.auth("ingest"),
                            )
                        )
                        if r.status_code != 202:
                            with lock:
                                bad.append(f"frame {fid}: {r.status_code} {r.text[:200]}")
                            return
                        with lock:
                            acked_frames.add(fid)
                    r = c.post(
                        f"/v1/rigs/rig-01/episodes/{eid}/end",
                        json={"ended_at": t0 + 0.2 * FRAMES_PER_EPISODE},
                        headers=rh.auth("ingest"),
                    )
                    if r.status_code != 202:
                        with lock:
                            bad.append(f"end {eid}: {r.status_code} {r.text[:200]}")
                        return
                    with lock:
                        ended.add(eid)
                except httpx.TransportError:
                    return  # the server was killed under this request
                n += 1

    threads = [threading.Thread(target=client, args=(k,), daemon=True) for k in range(N_CLIENTS)]
    for t in threads:
        t.start()

    def mid_analysis() -> bool:
        st = dict(rh.rows(db_url, "SELECT status, count(*) FROM episodes GROUP BY status"))
        done = sum(int(st.get(s, 0)) for s in ANALYSED)
        waiting = rh.rows(db_url, "SELECT count(*) FROM frames WHERE status = 'queued'")[0][0]
        return done >= 1 and (int(st.get("analyzing", 0)) >= 1 or waiting > 0)

    try:
        rh.wait_for(mid_analysis, 60.0, "an analysed episode and another still waiting")
        assert bad == [], bad
        server.kill9()
    finally:
        stop.set()
        server.stop()
    for t in threads:
        t.join(30)
    assert bad == [], bad
    left_queued = rh.rows(db_url, "SELECT count(*) FROM frames WHERE status = 'queued'")[0][0]
    analyzing = "SELECT count(*) FROM episodes WHERE status = 'analyzing'"
    left_analyzing = rh.rows(db_url, analyzing)[0][0]
    assert left_queued + left_analyzing > 0  # the kill did land with work pending

    server = rh.Server(cfg, tmp_path / "serve.log")
    try:

        def settled() -> bool:
            q = rh.rows(db_url, "SELECT count(*) FROM frames WHERE status = 'queued'")[0][0]
            rows = rh.rows(db_url, "SELECT episode_id, status FROM episodes")
            a = {e for e, s in rows if s == "analyzing"}
            return q == 0 and not (a & ended)

        rh.wait_for(settled, 90.0, "every acknowledged frame and ended episode to be processed")
    finally:
        server.stop()

    frames = dict(rh.rows(db_url, "SELECT frame_uid, status FROM frames"))
    missing = sorted(acked_frames - set(frames))
    assert missing == [], missing
    assert {fid: frames[fid] for fid in acked_frames if frames[fid] != "processed"} == {}
    status = dict(rh.rows(db_url, "SELECT episode_id, status FROM episodes"))
    assert {e: status[e] for e in ended if status[e] not in ANALYSED} == {}
    assert {status[e] for e in ended} <= {"ok"}, {e: status[e] for e in ended}
    dup = rh.rows(
        db_url,
        "SELECT e.episode_id, m.camera_id, m.kind, count(*) FROM metrics m "
        "JOIN episodes e ON e.pk = m.episode_pk GROUP BY e.episode_id, m.camera_id, m.kind "
        "HAVING count(*) > 1",
    )
    assert dup == []
    n_frames = dict(
        rh.rows(
            db_url,
            "SELECT e.episode_id || '/' || f.camera_id, count(*) FROM frames f "
            "JOIN episodes e ON e.pk = f.episode_pk GROUP BY e.episode_id, f.camera_id",
        )
    )
    drift = rh.rows(
        db_url,
        "SELECT e.episode_id || '/' || m.camera_id, m.n_samples FROM metrics m "
        "JOIN episodes e ON e.pk = m.episode_pk WHERE m.kind = 'fixed_tag_drift_mm'",
    )
    assert drift, "no drift metric was written"
    assert {k: n for k, n in drift if n != n_frames.get(k)} == {}
    referenced = {
        str((tmp_path / "spool" / p).resolve())
        for (p,) in rh.rows(db_url, "SELECT spool_path FROM frames WHERE spool_path IS NOT NULL")
    }
    files = {str(p.resolve()) for p in (tmp_path / "spool").rglob("*") if p.is_file()}
    assert files <= referenced, sorted(files - referenced)[:5]
