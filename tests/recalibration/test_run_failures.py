"""Runs that must fail: robot faults and hangs, a silent camera, the time limit, a board knocked
mid-run, too few detections. Each ends failed with its reason, stop sent, alert raised, and the
active version unchanged."""

from __future__ import annotations

import dataclasses

import numpy as np
from recal_sim import manager, wrist_sim

from service.geometry import make_T, rvec_to_R
from service.recalibration.simcapture import SimCapture
from service.sim import Scene, SimBoard
from service.storage import Database


def active_id(db: Database, rig_id: str) -> int | None:
    with db.read() as uow:
        v = uow.calibrations.active(rig_id)
        return None if v is None else v.id


def firing_kinds(db: Database, rig_id: str) -> list[str]:
    with db.read() as uow:
        return [a.kind.value for a in uow.alerts.firing(rig_id)]


def test_a_robot_fault_fails_the_run_sends_stop_and_keeps_the_active_version(
    sqlite_db: Database,
) -> None:
    sim = wrist_sim(n_poses=6, holdout=1)
    mgr = manager(sqlite_db, sim)
    before = active_id(sqlite_db, sim.rig.id)
    sim.robot.faults.fail_on_move.add(3)
    run = mgr.start(sim.rig.id, reason="test")
    with sqlite_db.read() as uow:
        done = uow.recalibrations.get(sim.rig.id, run.id)
    assert done.state == "failed"
    assert done.error is not None and done.error["code"] == "robot_fault"
    assert done.error["stop_sent"] is True and done.poses_done == 2
    assert len(sim.robot.stop_times_s) == 1
    assert active_id(sqlite_db, sim.rig.id) == before
    assert firing_kinds(sqlite_db, sim.rig.id) == ["recalibration_failed"]
    # the rig is free again
    mgr.spawn = lambda work: None
    assert mgr.start(sim.rig.id, reason="again").id != run.id


def test_a_hanging_move_times_out(sqlite_db: Database) -> None:
    sim = wrist_sim(n_poses=6, holdout=1)
    sim.robot.move_timeout_s = 20.0
    mgr = manager(sqlite_db, sim)
    sim.robot.hang_next_move()
    run = mgr.start(sim.rig.id)
    with sqlite_db.read() as uow:
        done = uow.recalibrations.get(sim.rig.id, run.id)
    assert done.state == "failed" and done.error is not None
    assert done.error["code"] == "robot_timeout"
    assert len(sim.robot.stop_times_s) >= 1


def test_a_silent_camera_fails_the_run_naming_it(sqlite_db: Database) -> None:
    sim = wrist_sim(n_poses=6, holdout=1)
    sim.capture.silent.add("wrist")
    mgr = manager(sqlite_db, sim)
    t0 = sim.clock.now()
    run = mgr.start(sim.rig.id)
    with sqlite_db.read() as uow:
        done = uow.recalibrations.get(sim.rig.id, run.id)
    assert done.state == "failed" and done.error is not None
    assert done.error["code"] == "camera_silent"
    assert done.error["details"]["cameras"] == ["wrist"]
    assert "wrist" in done.error["message"]
    # it waited settle + the capture time-out after the first move, not forever
    assert sim.clock.now() - t0 < 30.0
    assert sim.robot.stop_times_s


def test_max_duration_is_enforced(sqlite_db: Database) -> None:
    sim = wrist_sim(n_poses=6, holdout=1)
    recal = sim.rig.recalibration.model_copy(update={"max_duration_s": 6.0})
    sim.rig = sim.rig.model_copy(update={"recalibration": recal})
    mgr = manager(sqlite_db, sim)
    run = mgr.start(sim.rig.id)
    with sqlite_db.read() as uow:
        done = uow.recalibrations.get(sim.rig.id, run.id)
    assert done.state == "failed" and done.error is not None
    assert done.error["code"] == "max_duration_exceeded"
    assert 0 < done.poses_done < 6


class KnockedAfter(SimCapture):
    """The scene changes once the robot has completed ``n`` moves."""

    def __init__(self, base: SimCapture, n: int, after: Scene) -> None:
        self.__dict__.update(base.__dict__)
        self.n = n
        self.after = after

    def scene_at(self, t_s: float) -> Scene:
        robot = self.robot
        done = getattr(robot, "moves_completed", 0)
        return self.after if done >= self.n else super().scene_at(t_s)


def _replace_capture(sim, capture: SimCapture) -> None:  # type: ignore[no-untyped-def]
    sim.clock._listeners[:] = [capture]
    sim.capture = capture


def test_a_board_knocked_mid_run_fails_validation_and_rejects_the_version(
    sqlite_db: Database,
) -> None:
    sim = wrist_sim(n_poses=10, holdout=3)
    board = sim.scene.board
    assert board is not None
    knock = make_T(rvec_to_R(np.radians([0.0, 0.0, 3.0])), [0.012, 0.008, 0.0])
    moved = dataclasses.replace(
        sim.scene,
        board=SimBoard(spec=board.spec, parent="base", T_parent_board=board.T_parent_board @ knock),
    )
    _replace_capture(sim, KnockedAfter(sim.capture, 6, moved))
    mgr = manager(sqlite_db, sim)
    before = active_id(sqlite_db, sim.rig.id)
    run = mgr.start(sim.rig.id, reason="board knocked")
    with sqlite_db.read() as uow:
        done = uow.recalibrations.get(sim.rig.id, run.id)
        assert done.result_version_id is not None
        version = uow.calibrations.get(sim.rig.id, done.result_version_id)
    assert done.state == "failed" and done.error is not None
    assert done.error["code"] == "validation_failed"
    assert "validation failed" in done.error["message"]
    assert done.validation is not None and done.validation["passed"] is False
    assert version.status == "rejected" and version.validation == done.validation
    assert active_id(sqlite_db, sim.rig.id) == before
    assert firing_kinds(sqlite_db, sim.rig.id) == ["recalibration_failed"]


def test_too_few_detections_fail_validation(sqlite_db: Database) -> None:
    sim = wrist_sim(n_poses=10, holdout=2)
    gone = dataclasses.replace(sim.scene, board=None)
    _replace_capture(sim, KnockedAfter(sim.capture, 5, gone))
    mgr = manager(sqlite_db, sim)
    before = active_id(sqlite_db, sim.rig.id)
    run = mgr.start(sim.rig.id)
    with sqlite_db.read() as uow:
        done = uow.recalibrations.get(sim.rig.id, run.id)
    assert done.state == "failed" and done.validation is not None
    failed = [c for c in done.validation["checks"] if not c["passed"]]
    assert any(c["name"] == "detections" and c["camera_id"] == "wrist" for c in failed)
    assert done.validation["detections"]["wrist"] == 4
    assert active_id(sqlite_db, sim.rig.id) == before
