"""``calwatch --help`` and ``calwatch calibrate [intrinsics] --help`` load no heavy module.

Issue 13 asks for under 0.5 s of CPU (``python -m bench cli`` measures it); what keeps them
there is that nothing of numpy, OpenCV, scipy, the config models or the database is imported
before a command runs. A fresh interpreter per command (what a user's shell starts).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("numpy", "cv2", "scipy", "sqlalchemy", "fastapi", "pydantic_settings")
HEAVY_SERVICE = ("service.config", "service.calibration", "service.vision", "service.storage")
PROBE = """
import json, sys
heavy, heavy_service = json.loads(sys.argv[2]), json.loads(sys.argv[3])
sys.argv = ["calwatch", *json.loads(sys.argv[1])]
from service.cli import main
code = 0
try:
    main()
except SystemExit as e:
    code = e.code
loaded = sorted(
    m for m in sys.modules if m.split(".")[0] in heavy or m.startswith(tuple(heavy_service))
)
print(json.dumps({"code": code, "loaded": loaded}), file=sys.stderr)
"""


@pytest.mark.parametrize(
    "args", [["--help"], ["calibrate", "--help"], ["calibrate", "intrinsics", "--help"]]
)
def test_help_imports_nothing_heavy(args: list[str]) -> None:
    done = subprocess.run(
        [
            sys.executable,
            "-c",
            PROBE,
            json.dumps(args),
            json.dumps(HEAVY),
            json.dumps(HEAVY_SERVICE),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    report = json.loads(done.stderr.strip().splitlines()[-1])
    assert report["code"] in (0, None), done.stderr
    assert "Usage" in done.stdout
    assert report["loaded"] == [], f"{args}: imported {report['loaded']}"


def test_a_command_still_runs_after_the_lazy_start() -> None:
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "service.cli",
            "calibrate",
            "intrinsics",
            "--board",
            "/nonexistent.yaml",
            "--camera-id",
            "c",
            "--out",
            "/tmp/never.yaml",
            "x.png",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == [
        "calwatch: board file /nonexistent.yaml does not exist"
    ]
