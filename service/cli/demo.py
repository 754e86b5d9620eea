"""``calwatch demo``: the whole story on the simulated tabletop rig, narrated.

The daemon runs on an embedded SQLite database under ``--dir`` and serves its API and status
page from the start (watch it live at the printed URL). A simulated capture worker renders what
the rig's cameras see and pushes it over HTTP, exactly as a real one would; then:

1. the true calibration is imported and activated (version 1);
2. clean episodes: the first establishes each camera's tag references, the next are checked;
3. the overhead camera is bumped (4 mm and 0.3 degrees);
4. the next episode is flagged, its drift alert fires and the recording gate closes;
5. the drift alert starts the automated recalibration (the simulated robot moves the wrist
   camera over the board); its result is compared with the true, bumped mounting;
6. clean episodes on the new version (the first measures its tag references, the second is
   checked against them), with the gate open again.

Scaled down to finish in minutes on a laptop: the wrist camera renders at 640x480 (the fixed
cameras keep their size: their tags are 1.2 m away), episodes last a few seconds, and the
recalibration uses ``RECAL_POSES`` board poses, one settled frame each. With ``--no-serve`` it prints a summary and
exits 0 when the story held (the bump flagged, the recalibration recovered it); 1 otherwise.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import typer

from service.cli._common import fail

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "example.yaml"
DEV_TOKENS = {"read": "dev-read-token", "ingest": "dev-ingest-token", "admin": "dev-admin-token"}
RIG = "arm-1"
#: The story's scale: episode length (s), frames per camera per second, recalibration poses.
EPISODE_S = 1.6
RATE_HZ = 5.0
RECAL_POSES = 20
RECAL_HOLDOUT = 5
RECAL_FRAMES_PER_POSE = 1
#: The bump of the overhead camera: translation (m) and rotation vector (rad).
BUMP_T_M = (0.004, -0.003, 0.0)
BUMP_R_RAD = (0.00524, 0.0, 0.0)  # 0.3 degrees
WRIST_SIZE = (640, 480)


@dataclass
class Summary:
    """What the story showed (printed at the end, and what the exit code is judged on)."""

    episodes: list[dict[str, Any]] = field(default_factory=list)
    bump_flagged: bool = False
    alert: str | None = None
    gate_closed_reason: str | None = None
    recalibration: str = "not run"
    recovered: bool = False
    error_mm: float | None = None
    error_deg: float | None = None
    clean_after: bool = False
    gate_open_after: bool = False
    elapsed_s: float = 0.0


def demo(
    port: int = typer.Option(8000, "--port", min=0, max=65535, help="TCP port of the daemon."),
    host: str = typer.Option("127.0.0.1", "--host", help="Address to bind."),
    no_serve: bool = typer.Option(False, "--no-serve", help="Print a summary and exit."),
    workdir: Path = typer.Option(Path("var/demo"), "--dir", help="Where the demo keeps its data."),
    config: Path = typer.Option(EXAMPLE, "--config", help="The rig configuration to demo."),
) -> None:
    """The whole story on the simulated tabletop rig: drift caught, alerted, recalibrated."""
    from rich.console import Console

    from service.cli._daemon import settings_or_exit, setup_logging

    console = Console()
    settings = settings_or_exit(config)
    setup_logging()
    if settings.rig(RIG) is None:
        fail(f"{config} has no rig {RIG!r} (the tabletop rig the demo simulates)")
    # the daemon's own log lines would interleave with the narration: keep warnings and up
    logging.getLogger("calwatch").setLevel(logging.ERROR)
    logging.getLogger("httpx").setLevel(logging.WARNING)
    logging.getLogger("uvicorn").setLevel(logging.WARNING)
    logging.getLogger("uvicorn.access").setLevel(logging.WARNING)
    story = Story(settings, workdir, console, host=host, port=0 if no_serve else port)
    try:
        summary = story.run()
    except KeyboardInterrupt:
        story.close()
        raise SystemExit(130) from None
    except Exception as e:
        story.close()
        fail(f"the demo stopped: {type(e).__name__}: {e}", 1)
    print_summary(console, summary)
    if no_serve:
        story.close()
        if not (summary.bump_flagged and summary.recovered):
            raise SystemExit(1)
        return
    console.print(
        f"\n[bold]Status page:[/] {story.url}/?token={DEV_TOKENS['read']}\n  (the page is open "
        "to anyone for the demo, status_page.public; the token, kept as a cookie, opens the "
        f"report pages it links)\n  API docs: {story.url}/docs   metrics: {story.url}/metrics\n"
        f"  tokens: read {DEV_TOKENS['read']}, ingest {DEV_TOKENS['ingest']}, "
        f"admin {DEV_TOKENS['admin']}\n  Ctrl-C stops the daemon."
    )
    try:
        story.wait()
    except KeyboardInterrupt:
        pass
    finally:
        story.close()


class Story:
    """The daemon, its HTTP server, the simulated rig, and the narrated steps."""

    def __init__(self, settings: Any, workdir: Path, console: Any, *, host: str, port: int):
        self.console = console
        self.workdir = workdir
        self.host = host
        self.port = port
        self.base_settings = settings
        self.daemon: Any = None
        self.server: Any = None
        self.thread: Any = None
        self.url = ""

    # -- set-up -------------------------------------------------------------------------------

    def _setup(self) -> None:
        import threading

        import numpy as np
        import uvicorn

        from service.daemon import build
        from service.recalibration.simcapture import scaled_scene
        from service.recalibration.simrig import make_sim_rig
        from service.sim import bump_camera, tabletop

        wd = self.workdir
        wd.mkdir(parents=True, exist_ok=True)
        db_path = wd / "calwatch.db"
        for p in (db_path, wd / "calwatch.db-wal", wd / "calwatch.db-shm"):
            p.unlink(missing_ok=True)
        rig = self.base_settings.rig(RIG)
        cams = [
            c.model_copy(update={"width": WRIST_SIZE[0], "height": WRIST_SIZE[1]})
            if c.id == "wrist"
            else c
            for c in rig.cameras
        ]
        # one settled frame per pose (sites keep 3): 0.1 mm / 0.02 deg here, a third faster
        recal = rig.recalibration.model_copy(update={"frames_per_pose": RECAL_FRAMES_PER_POSE})
        rig = rig.model_copy(update={"cameras": cams, "recalibration": recal})
        sizes = {"wrist": WRIST_SIZE}
        # the rig as the recalibration will find it: overhead bumped (in the run's own clock)
        bump = bump_camera("overhead", 0.0, BUMP_T_M, BUMP_R_RAD)
        self.sim = make_sim_rig(
            rig,
            n_poses=RECAL_POSES,
            holdout=RECAL_HOLDOUT,
            perturbations=(bump,),
            sizes=sizes,
            pose_seed=3,
        )
        # the recording scene: the same rig, bumped at BUMP_AT_S of its own time
        self.scenario = tabletop(seed=0, duration_s=120.0)
        base = scaled_scene(self.scenario.scene, sizes)
        self.bump_at_s = 3 * (EPISODE_S + 1.0)
        self.scene = base.with_perturbations(
            bump_camera("overhead", self.bump_at_s, BUMP_T_M, BUMP_R_RAD)
        )
        self.t_sim = 0.0
        self.time_base_s = float(np.floor(time.time()))
        settings = self.base_settings.model_copy(
            update={
                "database_url": f"sqlite:///{db_path.resolve()}",
                "spool_dir": str((wd / "spool").resolve()),
                "rigs": [self.sim.rig],
                "status_page": self.base_settings.status_page.model_copy(update={"public": True}),
            }
        )
        self.settings = settings
        self.daemon = build(settings)
        # the daemon's recalibrations drive the simulated rig: its robot, its cameras' frames
        # (rendered straight into the run's frame collectors) and its clock
        mgr = getattr(self.daemon.app.state, "recalibrations", None)
        if mgr is not None:
            mgr.robots[RIG] = self.sim.robot
            mgr.collectors = self.sim.collectors
            mgr.clock = self.sim.clock
        self.server = uvicorn.Server(
            uvicorn.Config(
                self.daemon.app, host=self.host, port=self.port, log_level="warning", lifespan="on"
            )
        )
        self.thread = threading.Thread(target=self.server.run, name="calwatch-demo", daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 30
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError(f"the daemon could not listen on {self.host}:{self.port}")
            time.sleep(0.05)
        bound = self.server.servers[0].sockets[0].getsockname()[1]
        self.url = f"http://{self.host}:{bound}"

    def run(self) -> Summary:
        from service.client import CalwatchClient

        t0 = time.monotonic()
        s = Summary()
        c = self.console
        c.rule("[bold]Calwatch demo: the tabletop rig (simulated)")
        with c.status("starting the daemon (embedded SQLite, migrations, rig arm-1)..."):
            self._setup()
        c.print(
            f"daemon up at [bold]{self.url}[/] — the status page ({self.url}/) follows the "
            "story live\n  rig arm-1: wrist (640x480, on the arm), overhead (1920x1080) and "
            "side (1280x800) fixed cameras, 4 table tags, a ChArUco board"
        )
        self.client = CalwatchClient(self.url, DEV_TOKENS["admin"], queue_full_retries=50)
        self._import_truth()

        c.rule("1. clean episodes")
        for i in (1, 2):
            s.episodes.append(self._episode(f"ep-{i}", note="clean"))
        c.rule("2. the overhead camera is bumped")
        self.t_sim = max(self.t_sim, self.bump_at_s + 0.5)
        c.print(
            f"  someone knocks the overhead camera: it moves {_norm_mm(BUMP_T_M):.1f} mm "
            f"and turns {math.degrees(BUMP_R_RAD[0]):.1f} deg (the daemon is not told)"
        )
        c.rule("3. the next episode")
        ep = self._episode("ep-3", note="after the bump")
        s.episodes.append(ep)
        s.bump_flagged = ep["status"] == "flagged"
        alerts = self._firing()
        if alerts:
            a = alerts[0]
            s.alert = f"{a['kind']} on {a['camera_id']}: {a['summary']}"
            c.print(f"  [red]alert {a['id']} fires[/] ({a['severity']}): {a['summary']}")
        gate = self.client.get_gate(RIG)
        if not gate["ok"]:
            s.gate_closed_reason = gate["reasons"][0]["message"]
            c.print(f"  [red]recording gate closed:[/] {s.gate_closed_reason}")

        c.rule("4. automated recalibration")
        self._recalibrate(s)

        c.rule("5. recording again on the new version")
        # the first episode on a version measures its tag references; the next is checked
        for i, note in ((4, "new version"), (5, "new version, checked")):
            s.episodes.append(self._episode(f"ep-{i}", note=note))
        last = s.episodes[-1]
        s.clean_after = last["status"] == "ok"
        gate = self.client.get_gate(RIG)
        s.gate_open_after = bool(gate["ok"])
        word = "[green]open[/]" if gate["ok"] else "[red]closed[/]"
        why = "; ".join(r["message"] for r in gate["reasons"])
        c.print(f"  recording gate {word}" + ("" if gate["ok"] else f": {why}"))
        s.elapsed_s = time.monotonic() - t0
        return s

    # -- steps --------------------------------------------------------------------------------

    def _import_truth(self) -> None:
        with self.daemon.db.write() as uow:
            v = uow.calibrations.create(
                RIG,
                cameras=self.sim.nominal,
                source="import",
                note="demo: the rig's true calibration before anything moved",
            )
            uow.calibrations.activate(RIG, v.id)
        self.console.print(
            f"  calibration version {v.id} imported and active (the true one; no tag "
            "references yet: the first episode measures them)"
        )

    def _episode(self, episode_id: str, *, note: str) -> dict[str, Any]:
        from concurrent.futures import ThreadPoolExecutor

        import numpy as np
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

        from service.sim.capture import SimCaptureWorker

        worker = SimCaptureWorker(
            self.client,
            RIG,
            self.scene,
            self.scenario.trajectory.pose,
            rate_hz=RATE_HZ,
            time_base_s=self.time_base_s,
            encoding="jpg",
        )
        t0 = self.t_sim
        n = int(EPISODE_S * RATE_HZ) + 1
        cams = worker.cameras
        start = self.client.start_episode(RIG, episode_id, self.time_base_s + t0)
        with Progress(
            TextColumn(f"  {episode_id} ({note}): rendering + sending"),
            BarColumn(),
            MofNCompleteColumn(),
            console=self.console,
            transient=True,
        ) as progress:
            task = progress.add_task("frames", total=n * len(cams))
            jobs = [(k, cam) for k in range(n) for cam in cams]
            # rendering dominates (OpenCV and numpy release the GIL): two frames at a time
            with ThreadPoolExecutor(max_workers=2) as pool:
                frames = pool.map(lambda kc: (kc, worker.frame(kc[1], t0 + kc[0] / RATE_HZ)), jobs)
                for (k, cam), (stamp, data) in frames:
                    self.client.post_frame(
                        RIG,
                        cam,
                        stamp,
                        data,
                        episode_id=episode_id,
                        frame_id=f"{episode_id}:{cam}:{k}",
                    )
                    progress.advance(task)
        times = np.arange(t0 - 0.25, t0 + EPISODE_S + 0.25, 0.01)
        states = [
            _State(self.time_base_s + float(t), self.scenario.trajectory.pose(float(t)))
            for t in times
        ]
        self.client.post_robot_states(RIG, states, episode_id=episode_id)
        self.client.end_episode(RIG, episode_id, self.time_base_s + t0 + EPISODE_S)
        self.t_sim = t0 + EPISODE_S + 1.0
        with self.console.status(f"  {episode_id}: detecting tags and analysing..."):
            body = self._wait_analysed(episode_id)
        return self._report_episode(body, start.calibration_version, note)

    def _wait_analysed(self, episode_id: str, timeout_s: float = 120.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        pipeline = self.daemon.pipeline
        while True:
            if pipeline is not None:
                pipeline.drain(timeout_s=5.0)
            body = self.client.get_episode(RIG, episode_id)
            if body["status"] not in ("recording", "analyzing"):
                return body
            if time.monotonic() > deadline:
                raise RuntimeError(f"episode {episode_id} was not analysed in {timeout_s:.0f} s")
            time.sleep(0.2)

    def _report_episode(
        self, body: dict[str, Any], version: int | None, note: str
    ) -> dict[str, Any]:
        status = body["status"]
        style = {"ok": "green", "flagged": "red"}.get(status, "yellow")
        self.console.print(
            f"  {body['episode_id']} ({note}, version {version}): [{style}]{status}[/]"
        )
        shown = ("fixed_tag_drift_mm", "camera_shift_mm", "wrist_discrepancy_mm")
        for m in body.get("metrics", []):
            if m["kind"] not in shown or m["value"] is None:
                continue
            mark = " [red]FLAGGED[/]" if m["flagged"] else ""
            est = " (reference established)" if m["detail"].get("reference_established") else ""
            thr = f" / {m['threshold']:g}" if m["threshold"] is not None else ""
            self.console.print(
                f"    {m['camera_id']:9s} {m['kind']:22s} {m['value']:7.3f}{thr} {m['unit']}{mark}{est}"
            )
        return {
            "episode_id": body["episode_id"],
            "status": status,
            "version": version,
            "note": note,
        }

    def _firing(self) -> list[dict[str, Any]]:
        with self.daemon.db.read() as uow:
            return [
                {
                    "id": a.id,
                    "kind": str(a.kind),
                    "camera_id": a.camera_id,
                    "severity": str(a.severity),
                    "summary": a.summary,
                }
                for a in uow.alerts.firing(RIG)
            ]

    def _recalibrate(self, s: Summary) -> None:
        import numpy as np
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

        from service.geometry import invert, rotation_angle_rad
        from service.recalibration.manager import Recalibrations

        mgr: Recalibrations | None = getattr(self.daemon.app.state, "recalibrations", None)
        if mgr is None:
            s.recalibration = "not available in this build (the daemon has no recalibration)"
            self.console.print(f"  [yellow]{s.recalibration}[/]")
            return
        # the daemon's own drift check (every 15 s) starts the run; doing its check now
        # only saves the wait. Whichever comes first, the alert starts one run. The example
        # config requires an arm (recalibration.require_armed): the operator arms the rig first.
        if mgr.requires_arm(RIG):
            mgr.arm(RIG, 3600.0)
            self.console.print("  the operator arms the rig for automatic runs (1 h)")
        started = mgr.check_drift()
        with self.daemon.db.read() as uow:
            runs = [r for r in uow.recalibrations.list(RIG, limit=5) if r.trigger == "drift"]
        run = started[0] if started else (runs[0] if runs else None)
        if run is None:
            s.recalibration = "not started (no drift alert fires, or auto_on_drift is off)"
            self.console.print(f"  [yellow]{s.recalibration}[/]")
            return
        self.console.print(
            f"  the drift alert starts run {run.id} (trigger {run.trigger}): the robot moves the "
            f"wrist camera through {run.poses_total} board poses while every camera watches"
        )
        with Progress(
            TextColumn("  {task.fields[state]:10s}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("poses"),
            console=self.console,
            transient=True,
        ) as progress:
            task = progress.add_task("run", total=run.poses_total, state="queued")
            while True:
                with self.daemon.db.read() as uow:
                    cur = uow.recalibrations.get(RIG, run.id)
                progress.update(task, completed=cur.poses_done, state=cur.state)
                if cur.finished:
                    break
                time.sleep(0.25)
        if cur.state != "succeeded":
            msg = (cur.error or {}).get("message", cur.state)
            s.recalibration = f"run {cur.id} {cur.state}: {msg}"
            self.console.print(f"  [red]{s.recalibration}[/] (the active calibration is unchanged)")
            return
        with self.daemon.db.read() as uow:
            active = uow.calibrations.active(RIG)
        truth = {c.camera_id: c for c in self.sim.truth()}
        assert active is not None
        cam = active.camera("overhead")
        assert cam is not None
        d = invert(truth["overhead"].T_parent_camera) @ cam.T_parent_camera
        s.error_mm = float(np.linalg.norm(d[:3, 3])) * 1000.0
        s.error_deg = float(np.degrees(rotation_angle_rad(np.eye(3), d[:3, :3])))
        s.recovered = active.id == cur.result_version_id
        s.recalibration = f"run {cur.id} succeeded: version {cur.result_version_id} active"
        self.console.print(
            f"  [green]run {cur.id} succeeded[/]: version {cur.result_version_id} validated and "
            f"activated; the drift alert resolved\n  overhead camera vs the true (bumped) mounting: "
            f"[bold]{s.error_mm:.2f} mm, {s.error_deg:.3f} deg[/] (the bump was "
            f"{np.linalg.norm(BUMP_T_M) * 1000:.1f} mm, {np.degrees(BUMP_R_RAD[0]):.1f} deg)"
        )

    # -- lifetime -----------------------------------------------------------------------------

    def wait(self) -> None:
        while self.thread is not None and self.thread.is_alive():
            self.thread.join(0.5)

    def close(self) -> None:
        if self.server is not None:
            self.server.should_exit = True
        if self.thread is not None:
            self.thread.join(10)
            self.thread = None
        if getattr(self, "client", None) is not None:
            self.client.close()
        if self.daemon is not None:
            self.daemon.close()
            self.daemon = None


def _norm_mm(t_m: tuple[float, float, float]) -> float:
    return 1000.0 * math.sqrt(sum(v * v for v in t_m))


@dataclass(frozen=True, slots=True)
class _State:
    timestamp_s: float
    T_base_ee: Any


def print_summary(console: Any, s: Summary) -> None:
    from rich.table import Table

    console.rule("[bold]Summary")
    t = Table(show_edge=False)
    for col in ("episode", "version", "status", ""):
        t.add_column(col)
    for e in s.episodes:
        style = {"ok": "green", "flagged": "red"}.get(e["status"], "yellow")
        t.add_row(e["episode_id"], str(e["version"]), f"[{style}]{e['status']}[/]", e["note"])
    console.print(t)
    yes = "[green]yes[/]"
    no = "[red]no[/]"
    console.print(f"bump caught (episode flagged): {yes if s.bump_flagged else no}")
    console.print(f"alert: {s.alert or 'none'}")
    console.print(f"gate closed by it: {s.gate_closed_reason or 'no'}")
    console.print(f"recalibration: {s.recalibration}")
    if s.error_mm is not None and s.error_deg is not None:
        console.print(
            f"recovered overhead mounting vs truth: {s.error_mm:.2f} mm, {s.error_deg:.3f} deg"
        )
    console.print(f"clean episode on the new version: {yes if s.clean_after else no}")
    console.print(f"gate open again: {yes if s.gate_open_after else no}")
    console.print(f"story time: {s.elapsed_s:.0f} s")
