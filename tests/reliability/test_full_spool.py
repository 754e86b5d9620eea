"""A spool disk that really fills up: 507, nothing acknowledged lost, recovery once space frees.

The spool is a 4 MiB tmpfs mounted for the test (root only; skipped with the reason when the
mount is refused), holding a 1.5 MiB ballast file, under a real ``calwatch serve`` with
``ingest.min_free_bytes: 0`` so the kernel's ENOSPC itself is what stops a write. Frames of
one long recording episode (its images stay spooled until it ends) are posted until the
server answers 507 ``insufficient_storage``; then: no partial or temporary file is left, every
acknowledged frame has its row and its complete image and is processed. The ballast is deleted (an operator
freeing space) and, with no restart, the next frames are acknowledged again.
"""

from __future__ import annotations

import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest
import rel_helpers as rh
from sqlalchemy import create_engine, text

SIZE = "4m"
BALLAST_BYTES = 1536 * 1024


@pytest.fixture
def small_disk() -> Iterator[Path]:
    mnt = Path(tempfile.mkdtemp(prefix="calwatch-spool-"))
    out = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={SIZE},mode=0755", "tmpfs", str(mnt)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    if out.returncode != 0:
        mnt.rmdir()
        pytest.skip(f"cannot mount a {SIZE} tmpfs for the spool: {out.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True, timeout=30)
        mnt.rmdir()


@pytest.mark.timeout(120)
def test_a_full_spool_disk_answers_507_loses_nothing_and_recovers(
    small_disk: Path, tmp_path: Path
) -> None:
    pngs = rh.rendered_pngs(n=3)["fixed"]
    spool = small_disk / "spool"
    ballast = small_disk / "ballast"
    ballast.write_bytes(b"\0" * BALLAST_BYTES)
    db_url = f"sqlite:///{tmp_path}/calwatch.db"
    cfg = rh.write_config(
        tmp_path / "calwatch.yaml",
        rh.fleet_config(db_url, spool, sample_hz=1000.0, ingest={"min_free_bytes": 0}),
    )
    server = rh.Server(cfg, tmp_path / "serve.log")
    acked: list[str] = []

    def post(i: int) -> int:
        meta = {
            "camera_id": "fixed-a",
            "timestamp": rh.T0 + 0.2 * i,
            "frame_id": f"f{i}",
            "episode_id": "long",
        }
        r = rh.post_frame(server, meta, pngs[i % len(pngs)])
        assert r.status_code in (202, 507), r.text
        if r.status_code == 202:
            assert r.json()["status"] == "queued"
            acked.append(f"f{i}")
        else:
            err = r.json()["error"]
            assert err["code"] == "insufficient_storage" and "free disk space" in err["message"]
        return r.status_code

    try:
        rh.start_episode(server, "long")
        codes = []
        i = 0
        while 507 not in codes[-1:] and i < 200:
            codes.append(post(i))
            i += 1
        assert codes[-1] == 507, "the 4 MiB disk never filled"
        full_at = len(acked)
        assert full_at >= 3
        for _ in range(3):  # it stays refused while full, and nothing gets acknowledged
            codes.append(post(i))
            i += 1
        assert codes[-3:] == [507, 507, 507]
        assert not [p for p in spool.rglob("*") if p.name.startswith(".tmp-")]

        def rows() -> dict[str, tuple[str, str]]:
            eng = create_engine(db_url)
            try:
                with eng.connect() as c:
                    q = c.execute(text("SELECT frame_uid, status, spool_path FROM frames")).all()
                return {u: (s, p) for u, s, p in q}
            finally:
                eng.dispose()

        rh.wait_for(
            lambda: all(s != "queued" for s, _ in rows().values()),
            60.0,
            "the acknowledged frames to be processed",
        )
        got = rows()
        assert sorted(got) == sorted(acked)
        assert {u for u, (s, _) in got.items() if s != "processed"} == set()
        sent = {f"f{k}": pngs[k % len(pngs)] for k in range(i)}
        for uid, (_, path) in got.items():  # the images of acknowledged frames are whole
            if path is not None:
                assert (spool / path).read_bytes() == sent[uid]

        ballast.unlink()  # space frees: ingest resumes without a restart
        after = [post(i + k) for k in range(3)]
        assert after == [202, 202, 202]
        assert len(acked) == full_at + 3
    finally:
        server.stop()
