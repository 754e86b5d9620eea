"""A real HTTP robot bridge over the simulated robot, speaking API.md's bridge contract.

``GET /state``, ``POST /move`` (answers once the motion is done), ``POST /stop``; plus, for
tests and demos, ``GET /sim/log`` (moves and stops seen) and ``POST /sim/faults`` (make a move
fail with 500 or hang until stopped). Errors are API.md's error JSON, never a traceback.
Moves take realistic time on the wall clock, or ``time_scale`` times less.
"""

from __future__ import annotations

import json
import socket
import threading
from typing import Any, Literal

import uvicorn
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field
from starlette.concurrency import run_in_threadpool

from service.errors import (
    BadInput,
    CalwatchError,
    PoseUnreachable,
    RobotFault,
    RobotRejected,
    RobotStopped,
    RobotTimeout,
)
from service.robots import MotionLimits, ReachLimits, RobotState, ScaledClock, SimRobot, WallClock
from service.robots.poses import parse_pose, pose_json

# The status each robot failure gets on the wire: the bridge contract's 4xx/5xx.
_STATUS: list[tuple[type[CalwatchError], int]] = [
    (BadInput, 422),
    (PoseUnreachable, 422),
    (RobotRejected, 409),
    (RobotStopped, 409),
    (RobotTimeout, 504),
    (RobotFault, 500),
]

DEFAULT_HANG_S = 600.0


class FaultsIn(BaseModel):
    """Faults to inject; move numbers count every /move received, from 1."""

    model_config = ConfigDict(extra="forbid")

    next_move: Literal["fail", "hang"] | None = None
    fail_on_move: int | None = Field(default=None, ge=1)
    hang_on_move: int | None = Field(default=None, ge=1)
    clear: bool = False


class BridgeLog:
    """What the bridge was asked, for tests that check stop was sent."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.calls: list[dict[str, Any]] = []

    def add(self, call: str, t_s: float, **extra: Any) -> None:
        with self._lock:
            self.calls.append({"call": call, "t": t_s, **extra})

    def snapshot(self) -> list[dict[str, Any]]:
        with self._lock:
            return list(self.calls)


def state_body(state: RobotState) -> dict[str, Any]:
    """/state's body: ``{"timestamp", "T_base_ee": pose (both forms), "moving"}``."""
    return {
        "timestamp": state.timestamp_s,
        "T_base_ee": pose_json(state.T_base_ee),
        "moving": state.moving,
    }


def _error(
    status: int, code: str, message: str, details: dict[str, Any] | None = None
) -> JSONResponse:
    return JSONResponse(
        status_code=status,
        content={"error": {"code": code, "message": message, "details": details or {}}},
    )


def create_app(robot: SimRobot, *, log: BridgeLog | None = None) -> FastAPI:
    """The bridge's FastAPI app over ``robot`` (its clock is the bridge's time base)."""
    app = FastAPI(title="Calwatch simulated robot bridge", docs_url=None, redoc_url=None)
    calls = log if log is not None else BridgeLog()
    app.state.robot = robot
    app.state.log = calls

    @app.exception_handler(CalwatchError)
    async def _calwatch_error(request: Request, exc: CalwatchError) -> JSONResponse:
        status = next((s for cls, s in _STATUS if isinstance(exc, cls)), 500)
        return _error(status, exc.code, exc.message, exc.details)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        first = exc.errors()[0] if exc.errors() else {}
        where = ".".join(str(p) for p in first.get("loc", ()) if p != "body") or "body"
        return _error(422, "bad_input", f"{where}: {first.get('msg', 'invalid request')}")

    @app.get("/state")
    def get_state() -> dict[str, Any]:
        """The robot now."""
        return state_body(robot.state())

    @app.post("/move")
    async def move(request: Request) -> JSONResponse:
        """Move to ``T_base_ee``; answers once the motion is done, with /state's body."""
        raw = await request.body()
        try:
            body = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise BadInput('the body must be JSON: {"T_base_ee": pose}') from None
        if not isinstance(body, dict) or "T_base_ee" not in body:
            raise BadInput("the body must be an object with T_base_ee (a pose)")
        target = parse_pose(body["T_base_ee"], where="T_base_ee")
        calls.add("move", robot.clock.now(), target=target.tolist())
        # The wait runs in a worker thread so /stop and /state stay responsive meanwhile.
        state = await run_in_threadpool(robot.move, target)
        return JSONResponse(state_body(state))

    @app.post("/stop")
    def stop() -> dict[str, Any]:
        """Stop now (also ends a move in progress or a hang)."""
        calls.add("stop", robot.clock.now())
        robot.stop()
        return {"stopped": True, **state_body(robot.state())}

    @app.get("/sim/log")
    def sim_log() -> dict[str, Any]:
        """Every move and stop received, and the robot's counters."""
        entries = calls.snapshot()
        return {
            "moves_requested": robot.moves_requested,
            "moves_completed": robot.moves_completed,
            "stops": sum(1 for c in entries if c["call"] == "stop"),
            "calls": entries,
        }

    @app.post("/sim/faults")
    def sim_faults(faults: FaultsIn) -> dict[str, Any]:
        """Inject faults: the next move (or move N) fails with 500 or hangs until stopped."""
        if faults.clear:
            robot.faults.fail_on_move.clear()
            robot.faults.hang_on_move.clear()
        if faults.next_move == "fail":
            robot.fail_next_move()
        elif faults.next_move == "hang":
            robot.hang_next_move()
        if faults.fail_on_move is not None:
            robot.faults.fail_on_move.add(faults.fail_on_move)
        if faults.hang_on_move is not None:
            robot.faults.hang_on_move.add(faults.hang_on_move)
        return {
            "fail_on_move": sorted(robot.faults.fail_on_move),
            "hang_on_move": sorted(robot.faults.hang_on_move),
        }

    return app


def make_bridge_robot(
    *,
    fail_on_move: int | None = None,
    hang_on_move: int | None = None,
    time_scale: float = 1.0,
    hang_s: float = DEFAULT_HANG_S,
    limits: MotionLimits | None = None,
    reach: ReachLimits | None = None,
) -> SimRobot:
    """The simulated robot a bridge drives, on the wall clock (sped up by ``time_scale``)."""
    clock = WallClock() if time_scale == 1.0 else ScaledClock(time_scale)
    return SimRobot(
        clock=clock,
        limits=limits,
        reach=reach,
        move_timeout_s=hang_s,
        fail_on_move=fail_on_move,
        hang_on_move=hang_on_move,
    )


def bind(host: str, port: int) -> socket.socket:
    """A listening TCP socket on ``host:port`` (port 0: any free port); OSError if taken."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    # IPPROTO_TCP explicitly: asyncio turns Nagle off only on sockets that say they are TCP;
    # without it every answer waits ~40 ms for the client's delayed ACK.
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(128)
    except OSError:
        sock.close()
        raise
    return sock


def serve(robot: SimRobot, sock: socket.socket) -> None:
    """Serve the bridge on ``sock`` until interrupted; a hang in progress is released on exit."""
    config = uvicorn.Config(create_app(robot), log_level="warning", timeout_graceful_shutdown=1)
    server = uvicorn.Server(config)
    try:
        server.run(sockets=[sock])
    finally:
        robot.stop()
        sock.close()
