"""Soak: a simulated 6-camera rig at its real rate against one ``calwatch serve`` (issue 14, 5).

The rig of ``bench_ingest`` (2 wrist, 4 fixed cameras, 1280x720, 30 FPS each, ``sample_hz`` 5)
streams to a real ``calwatch serve`` on SQLite in its own process: 180 frames/s paced on the
wall clock by 6 sender threads (one per camera, each a keep-alive connection; a frame more than 1 s behind its time is dropped, as a camera whose sender fell behind), robot states at 100 Hz (posted
20 at a time, 5 posts/s), and episodes of ``EPISODE_S`` started and ended back to back. Robot
time is the wall clock. Retention is configured short (``ingest.retention_days`` and
``image_retention_days`` of minutes), so that bounded storage shows within the run.

The client is cheap: a pool of frames is rendered once (4 poses per camera, JPEG), each request
body is pre-built bytes with only the multipart ``meta`` part made per frame. The robot holds each
of the 4 poses for 1 s (switching 1/60 s past a whole second, between two 30 FPS frames), and its
states report the pose whose frames are being sent, so frames and robot states agree.

Each ``sample_s`` the daemon is sampled: RSS, open files, threads (psutil), database size
(the SQLite file with its WAL), spool size, the ingest queue depth (``/metrics``), rows in
``frames`` / ``detections`` / ``robot_states``, and the client's sent and refused counts. The
table is printed and a PNG plot written to ``bench/results/soak.png`` (``soak-quick.png`` quick).

Checks (printed, and rows with value 1 = holds, 0 = does not):
- RSS growth under 10 %: the largest RSS after the warm-up against the RSS at its end
  (warm-up: 5 minutes full, 1 minute quick);
- database and spool bounded: over the samples after warm-up + retention + one episode (at
  least the last 30 % of the run), the peak of the second half is within 10 % of the peak of
  the first (the rows of ``frames``, ``detections`` and ``robot_states`` are reported the same
  way, to show which table grows);
- no error: no 5xx answer, no refused send (a 4xx other than 429), no transport error, no
  ``failed`` frame, no ERROR / CRITICAL / Traceback line in the daemon's log;
- the real rate kept up (reported beside the others): no frame shed by 429 (the detection
  queue full: API.md's documented back-pressure, counted apart from errors; the sender drops
  that frame as a camera would) and none dropped late, and frames detected at >= 95 % of the
  30/s sampled. On a machine whose cores are taken by other work this is what fails first.

Full: 60 minutes, episodes of 60 s, retention 5 minutes, sampled each minute. Quick (the
default of ``make bench``): 5 minutes, episodes of 30 s, retention 1 minute, sampled every
15 s. ``python -m bench soak`` runs quick by default, ``--full`` the hour.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import sqlite3
import sys
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import psutil
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "reliability"))

import rel_helpers as rh

from bench.bench_ingest import ADMIN, EXAMPLE, INGEST, RIG6, _rig6
from service.config import load_settings, nominal_cameras, nominal_tag_references
from service.sim.scenarios import tabletop

NAME = "soak"
RESULTS = Path(__file__).resolve().parent / "results"
READ = {"Authorization": "Bearer dev-read-token"}
FPS = 30.0
STATES_HZ = 100.0
STATES_PER_POST = 20
N_POSES = 4
POSE_HOLD_S = 1.0
POSE_SWITCH_OFFSET_S = 1.0 / 60.0
MAX_LATE_S = 1.0
BOUNDARY = "calwatch-soak-boundary"
ERROR_LINE = re.compile(r"\b(ERROR|CRITICAL)\b|Traceback")


@dataclass(frozen=True)
class Mode:
    duration_s: float
    episode_s: float
    retention_s: float
    sample_s: float
    warmup_s: float


FULL = Mode(duration_s=3600.0, episode_s=60.0, retention_s=300.0, sample_s=60.0, warmup_s=300.0)
QUICK = Mode(duration_s=300.0, episode_s=30.0, retention_s=60.0, sample_s=15.0, warmup_s=60.0)


@dataclass
class Counts:
    """What the client saw (guarded by ``lock``)."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    frames_sent: int = 0
    queued: int = 0
    sampled_out: int = 0
    states_sent: int = 0
    episodes: int = 0
    status_5xx: int = 0
    refused: int = 0
    transport_errors: int = 0
    dropped: int = 0
    shed: int = 0
    latencies: list[float] = field(default_factory=list)
    examples: list[str] = field(default_factory=list)

    def bad(self, what: str) -> None:
        with self.lock:
            if len(self.examples) < 10:
                self.examples.append(what)


def _row(metric: str, value: float, unit: str, note: str = "") -> dict[str, Any]:
    return {"benchmark": NAME, "metric": metric, "value": value, "unit": unit, "note": note}


def _config(tmp: Path, cameras: list[dict[str, Any]], mode: Mode) -> Path:
    doc = yaml.safe_load(EXAMPLE.read_text())
    rig = doc["rigs"][0]
    rig["cameras"] = cameras
    rig["robot"] = {"adapter": "none"}
    rig["monitoring"] = {"sample_hz": 5.0}
    days = mode.retention_s / 86400.0
    doc.update(
        database_url=f"sqlite:///{tmp}/soak.db",
        spool_dir=str(tmp / "spool"),
        ingest={
            "min_free_bytes": 0,
            "retention_days": days,
            "image_retention_days": days,
        },
    )
    doc.pop("alerts", None)  # no receivers here: deliveries to nowhere would log errors
    path = tmp / "soak.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _pool() -> tuple[list[dict[str, Any]], dict[str, list[bytes]], list[np.ndarray]]:
    """Config entries, ``N_POSES`` JPEGs per camera and the ee poses they were rendered at
    (``bench_ingest``'s rig renders pose k at tabletop time 0.5 k)."""
    entries, pngs = _rig6(N_POSES)
    jpegs = {
        cid: [
            cv2.imencode(
                ".jpg",
                cv2.imdecode(np.frombuffer(p, np.uint8), cv2.IMREAD_UNCHANGED),
                [cv2.IMWRITE_JPEG_QUALITY, 92],
            )[1].tobytes()
            for p in ps
        ]
        for cid, ps in pngs.items()
    }
    sc = tabletop(seed=0, duration_s=10.0)
    poses = [sc.trajectory.pose(0.5 * k) for k in range(N_POSES)]
    return entries, jpegs, poses


def _pose_index(t_rel: float) -> int:
    return int(np.floor((t_rel - POSE_SWITCH_OFFSET_S) / POSE_HOLD_S)) % N_POSES


def _body(meta: dict[str, Any], jpeg: bytes) -> bytes:
    head = (
        f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="meta"\r\n'
        f"Content-Type: application/json\r\n\r\n{json.dumps(meta)}\r\n"
        f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="image"; filename="f.jpg"\r\n'
        "Content-Type: image/jpeg\r\n\r\n"
    ).encode()
    return head + jpeg + f"\r\n--{BOUNDARY}--\r\n".encode()


class Rig:
    """The client: senders, robot states and episodes, all paced on the wall clock."""

    def __init__(
        self,
        url: str,
        jpegs: dict[str, list[bytes]],
        poses: list[np.ndarray],
        mode: Mode,
        t0: float,
    ) -> None:
        self.url = url
        self.jpegs = jpegs
        self.poses = [p.tolist() for p in poses]
        self.mode = mode
        self.t0 = t0  # wall clock = robot time; the run's start
        self.ids = [cid for cid, _ in RIG6]
        self.counts = Counts()
        self.stop = threading.Event()
        self.episode_of: dict[int, str] = {}
        self._ep_lock = threading.Lock()
        self._ep_ready = threading.Condition(self._ep_lock)
        # Each sender's next frame time (run-relative s): an episode is ended only once every
        # camera has sent (or dropped) its frames, as a recorder ends it after its last frame.
        self.sent_until_s: dict[int, float] = {}
        self._sent = threading.Condition()

    def _episode_id(self, t_rel: float) -> str | None:
        """The episode recording at ``t_rel``, once started (waits briefly for its start)."""
        k = int(t_rel // self.mode.episode_s)
        with self._ep_ready:
            self._ep_ready.wait_for(lambda: k in self.episode_of or self.stop.is_set(), 5.0)
            return self.episode_of.get(k)

    def _check(self, r: httpx.Response, what: str, ok: tuple[int, ...]) -> bool:
        if r.status_code in ok:
            return True
        if r.status_code == 429:  # the daemon shedding load, as API.md documents: dropped
            with self.counts.lock:
                self.counts.shed += 1
            return False
        with self.counts.lock:
            if r.status_code >= 500:
                self.counts.status_5xx += 1
            else:
                self.counts.refused += 1
        self.counts.bad(f"{what}: {r.status_code} {r.text[:200]}")
        return False

    def sender(self, cam: int) -> None:
        """Camera ``cam``'s stream: frame n at ``t0 + n / FPS``; a frame more than
        ``MAX_LATE_S`` behind its time is dropped (as a camera's sender that fell behind)."""
        cid = self.ids[cam]
        with httpx.Client(base_url=self.url, timeout=30, trust_env=False) as h:
            n = 0
            while not self.stop.is_set():
                t_rel = n / FPS
                if t_rel >= self.mode.duration_s:
                    self._sent_to(cam, float("inf"))
                    return
                wait = self.t0 + t_rel - time.time()
                if wait > 0:
                    if self.stop.wait(wait):
                        return
                elif wait < -MAX_LATE_S:
                    with self.counts.lock:
                        self.counts.dropped += 1
                    n += 1
                    self._sent_to(cam, n / FPS)
                    continue
                ep = self._episode_id(t_rel)
                if ep is None:
                    return
                meta = {
                    "camera_id": cid,
                    "timestamp": self.t0 + t_rel,
                    "episode_id": ep,
                    "frame_id": f"{ep}:{cid}:{n}",
                }
                jpeg = self.jpegs[cid][_pose_index(t_rel)]
                sent = time.perf_counter()
                try:
                    r = h.post(
                        "/v1/rigs/arm-1/frames",
                        content=_body(meta, jpeg),
                        headers={
                            **INGEST,
                            "Content-Type": f"multipart/form-data; boundary={BOUNDARY}",
                        },
                    )
                except httpx.HTTPError as e:
                    with self.counts.lock:
                        self.counts.transport_errors += 1
                    self.counts.bad(f"frame {meta['frame_id']}: {e!r}")
                else:
                    latency = time.perf_counter() - sent
                    if self._check(r, f"frame {meta['frame_id']}", (202,)):
                        status = r.json()["status"]
                        with self.counts.lock:
                            self.counts.frames_sent += 1
                            self.counts.latencies.append(latency)
                            if status == "queued":
                                self.counts.queued += 1
                            else:
                                self.counts.sampled_out += 1
                n += 1
                self._sent_to(cam, n / FPS)

    def _sent_to(self, cam: int, t_rel: float) -> None:
        with self._sent:
            self.sent_until_s[cam] = t_rel
            self._sent.notify_all()

    def _wait_senders_past(self, t_rel: float, timeout_s: float = 30.0) -> None:
        """Until every camera's sender is past ``t_rel`` (or stopped, or ``timeout_s``)."""
        with self._sent:
            self._sent.wait_for(
                lambda: (
                    self.stop.is_set()
                    or (
                        len(self.sent_until_s) == len(self.ids)
                        and min(self.sent_until_s.values()) >= t_rel
                    )
                ),
                timeout_s,
            )

    def states(self) -> None:
        dt = 1.0 / STATES_HZ
        with httpx.Client(base_url=self.url, timeout=30, trust_env=False) as h:
            k = 0
            while not self.stop.is_set():
                first = k * STATES_PER_POST
                # posted once the last of the batch is past, as a robot streams its FK
                due = self.t0 + (first + STATES_PER_POST - 1) * dt
                wait = due - time.time()
                if wait > 0 and self.stop.wait(wait):
                    return
                if first * dt >= self.mode.duration_s + 1.0:
                    return
                states = []
                for i in range(first, first + STATES_PER_POST):
                    t_rel = (i - 0.5 * STATES_HZ) * dt  # from 0.5 s before the first frame
                    states.append(
                        {
                            "timestamp": self.t0 + t_rel,
                            "T_base_ee": {"matrix": self.poses[_pose_index(t_rel)]},
                        }
                    )
                try:
                    r = h.post(
                        "/v1/rigs/arm-1/robot-states", json={"states": states}, headers=INGEST
                    )
                except httpx.HTTPError as e:
                    with self.counts.lock:
                        self.counts.transport_errors += 1
                    self.counts.bad(f"robot states {k}: {e!r}")
                else:
                    if self._check(r, f"robot states {k}", (202,)):
                        with self.counts.lock:
                            self.counts.states_sent += len(states)
                k += 1

    def episodes(self) -> None:
        """Episode k records [k E, (k+1) E) of the run: started at its start, ended 1.5 s
        after its end (its last frames are in by then; the next one already records)."""
        E = self.mode.episode_s
        n_eps = int(np.ceil(self.mode.duration_s / E))
        with httpx.Client(base_url=self.url, timeout=30, trust_env=False) as h:
            events: list[tuple[float, str, int]] = []
            for k in range(n_eps):
                events.append((k * E - 0.2, "start", k))
                events.append((min((k + 1) * E, self.mode.duration_s) + 1.5, "end", k))
            events.sort()
            for at, what, k in events:
                wait = self.t0 + at - time.time()
                if wait > 0 and self.stop.wait(wait):
                    return
                if what == "start":
                    ep = f"soak-{k:04d}-{uuid.uuid4().hex[:6]}"
                    r = h.post(
                        "/v1/rigs/arm-1/episodes",
                        json={"episode_id": ep, "started_at": self.t0 + k * E},
                        headers=INGEST,
                    )
                    if self._check(r, f"start {ep}", (201,)):
                        with self._ep_ready:
                            self.episode_of[k] = ep
                            self._ep_ready.notify_all()
                        with self.counts.lock:
                            self.counts.episodes += 1
                else:
                    ep_or_none = self.episode_of.get(k)
                    if ep_or_none is None:
                        continue
                    end_rel = min((k + 1) * E, self.mode.duration_s)
                    self._wait_senders_past(end_rel)
                    end = self.t0 + end_rel
                    r = h.post(
                        f"/v1/rigs/arm-1/episodes/{ep_or_none}/end",
                        json={"ended_at": end},
                        headers=INGEST,
                    )
                    self._check(r, f"end {ep_or_none}", (200, 202))


def _dir_bytes(path: Path) -> int:
    total = 0
    for root, _, files in os.walk(path):
        for f in files:
            with contextlib.suppress(OSError):
                total += os.stat(os.path.join(root, f)).st_size
    return total


def _metric(text: str, name: str) -> float | None:
    for line in text.splitlines():
        if line.startswith(name + " ") or line.startswith(name + "{"):
            return float(line.rsplit(" ", 1)[1])
    return None


def _sample(server: rh.Server, tmp: Path, rig: Rig, t_start: float) -> dict[str, Any]:
    p = psutil.Process(server.proc.pid)
    with p.oneshot():
        rss = p.memory_info().rss
        fds = p.num_fds()
        threads = p.num_threads()
        cpu = p.cpu_times()
    db = sum(
        (tmp / f"soak.db{suffix}").stat().st_size
        for suffix in ("", "-wal", "-shm")
        if (tmp / f"soak.db{suffix}").exists()
    )
    r = server.client.get("/metrics", headers=READ, timeout=30)
    depth = _metric(r.text, "calwatch_ingest_queue_depth") if r.status_code == 200 else None
    uri = f"file:{tmp / 'soak.db'}?mode=ro"
    with sqlite3.connect(uri, uri=True, timeout=30) as con:
        rows = {
            t: con.execute(f"SELECT count(*) FROM {t}").fetchone()[0]
            for t in ("frames", "detections", "robot_states")
        }
        failed = con.execute("SELECT count(*) FROM frames WHERE status = 'failed'").fetchone()[0]
        waiting = con.execute("SELECT count(*) FROM frames WHERE status = 'queued'").fetchone()[0]
        detected = con.execute("SELECT count(*) FROM frames WHERE status = 'processed'").fetchone()[
            0
        ]
        spooled = con.execute(
            "SELECT count(*) FROM frames WHERE spool_path IS NOT NULL"
        ).fetchone()[0]
    with rig.counts.lock:
        sent, queued, states = rig.counts.frames_sent, rig.counts.queued, rig.counts.states_sent
        bad = rig.counts.status_5xx + rig.counts.refused + rig.counts.transport_errors
        shed = rig.counts.shed
    return {
        "t_s": time.time() - t_start,
        "rss_mib": rss / 2**20,
        "open_files": fds,
        "threads": threads,
        "cpu_s": cpu.user + cpu.system,
        "db_mib": db / 2**20,
        "spool_mib": _dir_bytes(tmp / "spool") / 2**20,
        "queue_depth": depth,
        "frames_rows": rows["frames"],
        "detection_rows": rows["detections"],
        "state_rows": rows["robot_states"],
        "spooled_images": spooled,
        "undetected": waiting,
        "detected": detected,
        "failed": failed,
        "frames_acked": sent,
        "frames_queued": queued,
        "states_acked": states,
        "client_errors": bad,
        "shed_429": shed,
    }


COLUMNS = (
    ("t_s", "t s", "{:7.0f}"),
    ("rss_mib", "RSS MiB", "{:8.1f}"),
    ("open_files", "fds", "{:5d}"),
    ("threads", "thr", "{:4d}"),
    ("cpu_s", "CPU s", "{:7.0f}"),
    ("db_mib", "DB MiB", "{:7.1f}"),
    ("spool_mib", "spool MiB", "{:9.1f}"),
    ("queue_depth", "queue", "{:6.0f}"),
    ("frames_rows", "frame rows", "{:10d}"),
    ("detection_rows", "det rows", "{:9d}"),
    ("state_rows", "state rows", "{:10d}"),
    ("spooled_images", "images", "{:7d}"),
    ("detected", "detected", "{:8d}"),
    ("failed", "failed", "{:6d}"),
    ("frames_acked", "frames acked", "{:12d}"),
    ("states_acked", "states acked", "{:12d}"),
    ("shed_429", "429s", "{:6d}"),
    ("client_errors", "errors", "{:6d}"),
)


def _table(samples: list[dict[str, Any]]) -> str:
    head = " ".join(
        f"{title:>{len(fmt.format(0 if 'd' in fmt else 0.0))}}" for _, title, fmt in COLUMNS
    )
    lines = [head, "-" * len(head)]
    for s in samples:
        cells = []
        for key, _, fmt in COLUMNS:
            v = s[key]
            width = len(fmt.format(0 if "d" in fmt else 0.0))
            cells.append(" " * (width - 1) + "-" if v is None else fmt.format(v))
        lines.append(" ".join(cells))
    return "\n".join(lines)


def _plot(samples: list[dict[str, Any]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array([s["t_s"] for s in samples]) / 60.0
    panels = (
        (("rss_mib", "RSS"),),
        (("db_mib", "database"), ("spool_mib", "spool")),
        (("open_files", "open files"), ("threads", "threads")),
        (("queue_depth", "ingest queue"), ("undetected", "undetected frames")),
        (
            ("detection_rows", "detections"),
            ("state_rows", "robot states"),
            ("frames_rows", "frames"),
        ),
    )
    ylabels = ("MiB", "MiB", "count", "frames", "rows")
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 11), sharex=True)
    for ax, panel, ylabel in zip(axes, panels, ylabels, strict=True):
        for key, label in panel:
            y = [np.nan if s[key] is None else float(s[key]) for s in samples]
            ax.plot(t, y, marker=".", label=label)
        ax.set_ylabel(ylabel)
        ax.legend(loc="upper left", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("minutes")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=70)
    plt.close(fig)


def _growth(samples: list[dict[str, Any]], key: str, after_s: float) -> tuple[float, int]:
    """How much ``key`` grew over the samples past ``after_s``: the peak of their second half
    against the peak of their first half, minus 1 (a sawtooth of episodes and retention
    passes gives ~0, steady growth its share); and how many samples that used."""
    ys = [float(s[key]) for s in samples if s["t_s"] >= after_s and s[key] is not None]
    if len(ys) < 4:
        return float("nan"), len(ys)
    half = len(ys) // 2
    first, second = max(ys[:half]), max(ys[half:])
    return (second / first - 1.0 if first > 0 else 0.0), len(ys)


def _error_lines(log: Path) -> list[str]:
    return [
        line for line in log.read_text(errors="replace").splitlines() if ERROR_LINE.search(line)
    ]


def run(quick: bool = False) -> list[dict[str, Any]]:
    return soak(QUICK if quick else FULL, "quick" if quick else "full")


def soak(mode: Mode, label: str) -> list[dict[str, Any]]:
    """One soak run of ``mode``; results named after ``label``."""
    t_render = time.perf_counter()
    entries, jpegs, poses = _pool()
    render_s = time.perf_counter() - t_render
    jpeg_kb = float(np.mean([len(j) for js in jpegs.values() for j in js])) / 1024
    with tempfile.TemporaryDirectory(prefix="calwatch-soak-") as d:
        tmp = Path(d)
        config = _config(tmp, entries, mode)
        log = tmp / "serve.log"
        server = rh.Server(config, log)
        try:
            settings = load_settings(config, {})
            rig_cfg = settings.rigs[0]
            body = {
                "cameras": [c.to_json() for c in nominal_cameras(rig_cfg)],
                "tag_references": [t.to_json() for t in nominal_tag_references(rig_cfg)],
            }
            r = server.client.post(
                "/v1/rigs/arm-1/calibrations?activate=true", json=body, headers=ADMIN
            )
            assert r.status_code == 201, r.text
            t_start = time.time() + 1.0
            rig = Rig(server.url, jpegs, poses, mode, t_start)
            threads = [
                threading.Thread(target=rig.episodes, name="soak-episodes"),
                threading.Thread(target=rig.states, name="soak-states"),
                *(
                    threading.Thread(target=rig.sender, args=(c,), name=f"soak-send-{c}")
                    for c in range(len(RIG6))
                ),
            ]
            client_cpu0 = sum(psutil.Process().cpu_times()[:2])
            for th in threads:
                th.start()
            samples = [_sample(server, tmp, rig, t_start)]
            print(_table(samples), file=sys.stderr, flush=True)
            k = 1
            while k * mode.sample_s <= mode.duration_s + 1e-6:
                wait = t_start + k * mode.sample_s - time.time()
                if wait > 0:
                    time.sleep(wait)
                samples.append(_sample(server, tmp, rig, t_start))
                print(_table(samples[-1:]).splitlines()[-1], file=sys.stderr, flush=True)
                k += 1
            rig.stop.set()
            for th in threads:
                th.join(60)
            client_cpu = sum(psutil.Process().cpu_times()[:2]) - client_cpu0
            # the last episode's analysis: wait for the queue to drain (bounded)
            deadline = time.time() + 60
            while time.time() < deadline:
                last = _sample(server, tmp, rig, t_start)
                if last["undetected"] == 0:
                    break
                time.sleep(2)
            final = _sample(server, tmp, rig, t_start)
            r_status = server.client.get("/v1/status", headers=READ)
            status_5xx_after = r_status.status_code >= 500
        finally:
            server.stop()
        error_lines = _error_lines(log)
    c = rig.counts
    elapsed = samples[-1]["t_s"]
    table = _table(samples)
    print(table)
    out_txt = RESULTS / f"soak-{label}-table.txt"
    RESULTS.mkdir(exist_ok=True)
    out_txt.write_text(table + "\n")
    png = RESULTS / ("soak.png" if label == "full" else f"soak-{label}.png")
    _plot(
        samples,
        png,
        f"calwatch soak ({label}): 6 x 720p cameras at 30 FPS, sample_hz 5,\nrobot states "
        f"100 Hz, episodes {mode.episode_s:.0f} s, retention {mode.retention_s / 60:.0f} min",
    )
    # checks
    base = next(s for s in samples if s["t_s"] >= mode.warmup_s - 1.0)
    later = [s for s in samples if s["t_s"] >= base["t_s"]]
    rss_max = max(s["rss_mib"] for s in later)
    rss_growth = (rss_max - base["rss_mib"]) / base["rss_mib"]
    steady_after = mode.warmup_s + mode.retention_s + mode.episode_s
    if steady_after > 0.7 * mode.duration_s:  # quick: keep at least the last 30 %
        steady_after = 0.7 * mode.duration_s
    growths = {
        key: _growth(samples, key, steady_after)
        for key in ("db_mib", "spool_mib", "detection_rows", "state_rows", "frames_rows")
    }
    rate = c.frames_sent / elapsed if elapsed > 0 else 0.0
    lat_ms = 1000 * np.asarray(c.latencies or [np.nan])
    p50, p99 = float(np.median(lat_ms)), float(np.percentile(lat_ms, 99))
    no_error = (
        c.status_5xx == 0
        and c.refused == 0
        and c.transport_errors == 0
        and final["failed"] == 0
        and not error_lines
        and not status_5xx_after
    )
    rss_ok = rss_growth < 0.10
    detected_per_s = samples[-1]["detected"] / elapsed if elapsed > 0 else 0.0
    needed_per_s = 5.0 * len(RIG6)
    kept_up = c.shed == 0 and c.dropped == 0 and detected_per_s >= 0.95 * needed_per_s
    db_ok = growths["db_mib"][0] < 0.10
    spool_ok = growths["spool_mib"][0] < 0.10
    print()
    print(
        f"sustained: {rate:.1f} frames/s acknowledged of 180 ({c.frames_sent} in {elapsed:.0f} s; "
        f"{c.queued} queued, {c.sampled_out} sampled out), {c.states_sent} "
        f"robot states ({c.states_sent / elapsed:.1f}/s), {c.episodes} episodes; "
        f"{c.dropped} dropped by the client as over 1 s late; acknowledgement p50 {p50:.0f} ms, p99 {p99:.0f} ms; client CPU {client_cpu:.0f} s, daemon CPU "
        f"{final['cpu_s']:.0f} s"
    )
    print(
        f"RSS growth after {mode.warmup_s / 60:.0f} min: {100 * rss_growth:.1f} % "
        f"({base['rss_mib']:.1f} -> max {rss_max:.1f} MiB): {'holds' if rss_ok else 'FAILS'}"
    )
    for key, (g, n) in growths.items():
        print(
            f"growth of {key} after {steady_after / 60:.1f} min ({n} samples, peak of the "
            f"second half against the first): {100 * g:.1f} %"
        )
    print(f"database bounded (< 10 %): {'holds' if db_ok else 'FAILS'}")
    print(f"spool bounded (< 10 %): {'holds' if spool_ok else 'FAILS'}")
    print(
        f"errors: {c.status_5xx} 5xx, {c.refused} refused, {c.transport_errors} transport, "
        f"{final['failed']} failed frames, {len(error_lines)} daemon error lines: "
        f"{'none' if no_error else 'FAILS'}"
    )
    for line in c.examples + error_lines[:10]:
        print(f"  {line[:300]}")
    print(
        f"real rate kept up: {detected_per_s:.1f} frames/s detected of {needed_per_s:.0f} "
        f"sampled, {c.shed} frames shed by 429, {c.dropped} dropped as late, "
        f"{final['undetected']} left undetected at the end: "
        f"{'holds' if kept_up else 'does NOT hold on this machine now'} (load average "
        f"{', '.join(f'{x:.1f}' for x in os.getloadavg())})"
    )
    print(f"plot: {png}; table: {out_txt}")
    note_run = (
        f"{mode.duration_s / 60:.0f} min, episodes {mode.episode_s:.0f} s, retention "
        f"{mode.retention_s / 60:.0f} min, sampled every {mode.sample_s:.0f} s"
    )
    return [
        _row(
            "frames_acked_per_s",
            round(rate, 1),
            "frames/s",
            f"target 180 (6 x 30 FPS); {c.frames_sent} acked, {c.queued} queued, "
            f"{c.dropped} dropped as > 1 s late, ack p50 {p50:.0f} ms, p99 {p99:.0f} ms; {note_run}; JPEG {jpeg_kb:.0f} KB, pool "
            f"rendered in {render_s:.0f} s",
        ),
        _row(
            "robot_states_acked_per_s",
            round(c.states_sent / elapsed, 1),
            "states/s",
            f"target 100; {c.episodes} episodes",
        ),
        _row(
            "rss_growth_after_warmup",
            round(100 * rss_growth, 1),
            "%",
            f"{base['rss_mib']:.1f} MiB at {base['t_s'] / 60:.0f} min, max {rss_max:.1f} "
            f"after; target < 10",
        ),
        _row(
            "db_growth_steady",
            round(100 * growths["db_mib"][0], 1),
            "%",
            f"peak of t >= {steady_after / 60:.1f} min's second half against its first; final {final['db_mib']:.1f} MiB, "
            f"{final['frames_rows']} frame rows (kept), {final['detection_rows']} detections, "
            f"{final['state_rows']} robot states",
        ),
        _row(
            "spool_growth_steady",
            round(100 * growths["spool_mib"][0], 1),
            "%",
            f"final {final['spool_mib']:.1f} MiB, {final['spooled_images']} images",
        ),
        _row("rss_growth_under_10_percent", int(rss_ok), "ok", ""),
        _row("db_bounded", int(db_ok), "ok", ""),
        _row("spool_bounded", int(spool_ok), "ok", ""),
        _row(
            "no_error",
            int(no_error),
            "ok",
            f"{c.status_5xx} 5xx, {c.refused} refused, {c.transport_errors} transport, "
            f"{final['failed']} failed frames, {len(error_lines)} daemon error lines",
        ),
        _row(
            "real_rate_kept_up",
            int(kept_up),
            "ok",
            f"{detected_per_s:.1f} frames/s detected of {needed_per_s:.0f} sampled; "
            f"{c.shed} shed (429), {c.dropped} dropped late; load average "
            f"{os.getloadavg()[1]:.1f} (5 min)",
        ),
        _row(
            "daemon_cpu_per_s",
            round(final["cpu_s"] / elapsed, 2),
            "cores",
            f"client {client_cpu / elapsed:.2f} cores",
        ),
    ]


if __name__ == "__main__":
    for row in run(quick="--quick" in sys.argv):
        print(row)
