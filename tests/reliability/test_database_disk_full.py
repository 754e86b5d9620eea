"""The DATABASE's disk fills up (the spool's has room): 507, nothing acknowledged lost, recovery.

A real ``calwatch serve`` on a database whose files live on a small tmpfs mounted for the test
(root only; skipped with the reason when the mount is refused); the spool is on the ordinary
disk. After the schema is made, a ballast file takes all but a little of the tmpfs. Then
batches of robot states and frames of one recording episode are posted until the database
refuses them. What the service does:

- a write the database cannot make is answered 507 ``insufficient_storage`` with API.md's
  error body, its message saying the database's disk is full (SQLITE_FULL, SQLSTATE 53100;
  before, a misleading 503 "not answering"): never a 500, the process stays up;
- nothing acknowledged is lost: every frame answered 202 ``queued`` has its row and is
  processed, every state batch answered 202 is stored, and a refused frame leaves no file in
  the spool;
- once the ballast is deleted (an operator freeing space), with no restart, the same requests
  are accepted again and the episode ends and is analysed.

SQLite (the file and its WAL on the tmpfs) and PostgreSQL (a private server whose data
directory is on the tmpfs; ``private_pg.py``).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import rel_helpers as rh
from private_pg import PrivatePostgres, unavailable_reason
from sqlalchemy import create_engine, text

STATES_PER_BATCH = 400
REFUSED = (507,)


def _mount(size: str) -> Path:
    mnt = Path(tempfile.mkdtemp(prefix="calwatch-dbdisk-"))
    out = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size},mode=0755", "tmpfs", str(mnt)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    if out.returncode != 0:
        mnt.rmdir()
        pytest.skip(f"cannot mount a {size} tmpfs for the database: {out.stderr.strip()}")
    return mnt


def _umount(mnt: Path) -> None:
    subprocess.run(["umount", "-l", str(mnt)], capture_output=True, timeout=30)
    shutil.rmtree(mnt, ignore_errors=True)


def _fill(mnt: Path, leave_bytes: int) -> Path:
    """A ballast file taking all but ``leave_bytes`` of the disk at ``mnt``."""
    ballast = mnt / "ballast"
    st = os.statvfs(mnt)
    free = st.f_bavail * st.f_frsize
    with ballast.open("wb") as f:
        f.truncate(0)
        chunk = b"\0" * (1 << 20)
        left = max(free - leave_bytes, 0)
        while left > 0:
            n = min(left, len(chunk))
            try:
                f.write(chunk[:n])
                f.flush()
            except OSError:
                break
            left -= n
    return ballast


@pytest.fixture(params=["sqlite", "postgresql"])
def db_on_small_disk(
    request: pytest.FixtureRequest, tmp_path: Path
) -> Iterator[tuple[str, Path, PrivatePostgres | None]]:
    """(database URL, the tmpfs holding it, the private server or None)."""
    if request.param == "sqlite":
        mnt = _mount("8m")
        try:
            yield f"sqlite:///{mnt}/calwatch.db", mnt, None
        finally:
            _umount(mnt)
        return
    why = unavailable_reason()
    if why:
        pytest.skip(f"no private PostgreSQL server: {why}")
    mnt = _mount("96m")
    try:
        try:
            pg = PrivatePostgres(base_dir=mnt)
            pg.start()
            pg.create_database()
        except (RuntimeError, OSError) as e:
            pytest.skip(f"could not start a private PostgreSQL server on a tmpfs: {e}")
        try:
            yield pg.url, mnt, pg
        finally:
            pg.destroy()
    finally:
        _umount(mnt)


def _states(t0: float, n: int) -> dict[str, Any]:
    pose = {"translation": [0.5, 0.0, 0.45], "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0]}
    return {
        "states": [
            {"timestamp": t0 + 0.001 * k, "T_base_ee": pose, "episode_id": "long"} for k in range(n)
        ]
    }


def _refused_ok(r: httpx.Response) -> bool:
    if r.status_code not in REFUSED:
        return False
    err = r.json()["error"]
    return (
        set(err) == {"code", "message", "details"}
        and err["code"] == "insufficient_storage"
        and "database's disk is full" in err["message"]
    )


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_full_database_disk_answers_507_loses_nothing_and_recovers(
    db_on_small_disk: tuple[str, Path, PrivatePostgres | None], tmp_path: Path
) -> None:
    db_url, mnt, _ = db_on_small_disk
    pngs = rh.rendered_pngs(n=3)["fixed"]
    spool = tmp_path / "spool"
    cfg = rh.write_config(
        tmp_path / "calwatch.yaml",
        rh.fleet_config(db_url, spool, sample_hz=1000.0, ingest={"workers": 1}),
    )
    server = rh.Server(cfg, tmp_path / "serve.log")
    acked_frames: list[str] = []
    acked_states = 0
    answers: list[tuple[str, int, str]] = []
    k = 0

    def post_frame(i: int) -> httpx.Response:
        meta = {
            "camera_id": "fixed-a",
            "timestamp": rh.T0 + 0.2 * i,
            "frame_id": f"f{i}",
            "episode_id": "long",
        }
        r = rh.post_frame(server, meta, pngs[i % len(pngs)])
        answers.append((f"f{i}", r.status_code, r.text[:200]))
        if r.status_code == 202:
            assert r.json()["status"] == "queued", r.text
            acked_frames.append(f"f{i}")
        return r

    def post_states(i: int) -> httpx.Response:
        nonlocal acked_states
        r = server.request(
            "POST",
            "/v1/rigs/rig-01/robot-states",
            "ingest",
            json=_states(rh.T0 + 0.2 * i, STATES_PER_BATCH),
        )
        answers.append((f"s{i}", r.status_code, r.text[:200]))
        if r.status_code == 202:
            acked_states += STATES_PER_BATCH
        return r

    try:
        rh.start_episode(server, "long")
        ballast = _fill(mnt, 1 << 20)
        refused = 0
        while refused < 3 and k < 400:
            a = post_states(k)
            b = post_frame(k)
            refused += sum(_refused_ok(x) for x in (a, b))
            k += 1
        bad = [x for x in answers if x[1] != 202 and not x[2].startswith('{"error"')]
        bad += [x for x in answers if x[1] not in (202, *REFUSED)]
        assert bad == [], bad[:5]
        assert refused >= 3, f"the database's disk never filled in {k} rounds"
        assert server.proc.poll() is None, server.tail()

        ballast.unlink()  # space frees: no restart
        rh.wait_for(lambda: post_states(k).status_code == 202, 60.0, "states to be accepted again")
        after = post_frame(k + 1)
        assert after.status_code == 202, after.text
        r = server.request(
            "POST",
            "/v1/rigs/rig-01/episodes/long/end",
            "ingest",
            json={"ended_at": rh.T0 + 0.2 * (k + 2)},
        )
        assert r.status_code == 202, r.text
        rh.wait_for(
            lambda: (
                server.request("GET", "/v1/rigs/rig-01/episodes/long", "read").json()["status"]
                not in ("recording", "analyzing")
            ),
            90.0,
            "the episode to be analysed after space freed",
        )
        ep = server.request("GET", "/v1/rigs/rig-01/episodes/long", "read").json()
    finally:
        server.stop()

    eng = create_engine(db_url)
    try:
        with eng.connect() as c:
            frames = dict(c.execute(text("SELECT frame_uid, status FROM frames")).all())
            n_states = c.execute(text("SELECT count(*) FROM robot_states")).scalar_one()
            paths = set(
                c.execute(
                    text("SELECT spool_path FROM frames WHERE spool_path IS NOT NULL")
                ).scalars()
            )
    finally:
        eng.dispose()
    missing = sorted(set(acked_frames) - set(frames))
    assert missing == [], missing
    assert {u: s for u, s in frames.items() if s != "processed"} == {}
    assert n_states >= acked_states  # a batch refused after its commit may be stored too
    assert ep["status"] == "ok", ep
    drift = {m["kind"]: m for m in ep["metrics"] if m["camera_id"] == "fixed-a"}
    assert drift["fixed_tag_drift_mm"]["n_samples"] == len(frames)
    files = {str(p.relative_to(spool)) for p in spool.rglob("*") if p.is_file()}
    assert files <= paths, sorted(files - paths)[:5]
    log = server.tail(1_000_000)
    assert "500 Internal Server Error" not in log, log[-3000:]
