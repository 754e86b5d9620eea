"""mrcal .cameramodel: what Calwatch writes, mrcal itself reads (Debian's python3-mrcal under
the system Python, as a subprocess), and what mrcal writes, Calwatch reads."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from formats_helpers import camera

from service.calibration import formats
from service.geometry import invert, transform_points

SYSTEM_PYTHON = "/usr/bin/python3"


def _mrcal_available() -> str | None:
    try:
        r = subprocess.run(
            [SYSTEM_PYTHON, "-c", "import mrcal"], capture_output=True, text=True, timeout=60
        )
    except (OSError, subprocess.TimeoutExpired) as e:
        return f"{SYSTEM_PYTHON} cannot run ({e})"
    return (
        None
        if r.returncode == 0
        else "mrcal is absent (Debian's python3-mrcal, .ci/run installs it)"
    )


_ABSENT = _mrcal_available()
needs_mrcal = pytest.mark.skipif(_ABSENT is not None, reason=_ABSENT or "")

#: Points in the parent frame, seen by the test camera (metres).
POINTS_PARENT = np.array([[0.05, -0.02, 0.6], [0.2, 0.12, 0.9], [-0.15, 0.1, 0.5]])


def _mrcal(script: str) -> dict[str, object]:
    r = subprocess.run(
        [SYSTEM_PYTHON, "-c", script], capture_output=True, text=True, timeout=120, check=False
    )
    assert r.returncode == 0, r.stderr
    out: dict[str, object] = json.loads(r.stdout.strip().splitlines()[-1])
    return out


@needs_mrcal
@pytest.mark.parametrize("kind", ["pinhole", "rational"])
def test_mrcal_reads_what_calwatch_writes(kind: str, tmp_path: Path) -> None:
    cal = camera(kind, parent="base", t=(0.02, -0.03, -0.4))
    path = tmp_path / "cam.cameramodel"
    path.write_text(formats.dump_camera(cal, "mrcal"))
    # p_cam = T_cam_parent @ p_parent; mrcal's extrinsics are rt_cam_ref with ref = parent.
    got = _mrcal(
        f"""
import json, numpy as np, mrcal
m = mrcal.cameramodel({str(path)!r})
lens, intr = m.intrinsics()
p_ref = np.array({POINTS_PARENT.tolist()!r})
p_cam = mrcal.transform_point_rt(m.extrinsics_rt_fromref(), p_ref)
print(json.dumps({{"lens": lens, "intrinsics": intr.tolist(), "size": m.imagersize().tolist(),
                  "px": mrcal.project(p_cam, lens, intr).tolist()}}))
"""
    )
    m = cal.intrinsics
    assert got["lens"] == {"pinhole": "LENSMODEL_OPENCV5", "rational": "LENSMODEL_OPENCV8"}[kind]
    assert got["size"] == [640, 480]
    np.testing.assert_array_equal(got["intrinsics"], [m.fx, m.fy, m.cx, m.cy, *m.dist])
    ours = m.project(transform_points(invert(cal.T_parent_camera), POINTS_PARENT))
    # mrcal's projection and OpenCV's agree for the OpenCV models, to rounding.
    np.testing.assert_allclose(got["px"], ours, rtol=0, atol=1e-6)


@needs_mrcal
def test_calwatch_reads_what_mrcal_writes(tmp_path: Path) -> None:
    path = tmp_path / "mrcal.cameramodel"
    _mrcal(
        f"""
import json, numpy as np, mrcal
m = mrcal.cameramodel(intrinsics=("LENSMODEL_OPENCV8",
                                  np.array([1210.5, 1208.25, 959.75, 539.5,
                                            0.12, -0.31, 1e-4, -2e-4, 0.05, 0.4, -0.2, 0.1])),
                      imagersize=np.array([1920, 1080]),
                      extrinsics_rt_fromref=np.array([0.01, -0.2, 0.03, 0.1, -0.05, 0.7]))
m.write({str(path)!r}, note="written by mrcal")
p_ref = np.array({POINTS_PARENT.tolist()!r})
p_cam = mrcal.transform_point_rt(m.extrinsics_rt_fromref(), p_ref)
print(json.dumps({{"px": mrcal.project(p_cam, *m.intrinsics()).tolist()}}))
"""
    )
    text = path.read_text()
    assert formats.detect_format(text) == "mrcal"
    cal = formats.load_camera_file(text, camera_id="overhead", parent="base")
    m = cal.intrinsics
    assert m.model == "rational" and (m.width, m.height) == (1920, 1080)
    assert (m.fx, m.fy, m.cx, m.cy) == (1210.5, 1208.25, 959.75, 539.5)
    np.testing.assert_array_equal(m.dist, [0.12, -0.31, 1e-4, -2e-4, 0.05, 0.4, -0.2, 0.1])
    assert cal.has_extrinsics and cal.parent == "base"
    px = _mrcal(
        f"""
import json, numpy as np, mrcal
m = mrcal.cameramodel({str(path)!r})
p_cam = mrcal.transform_point_rt(m.extrinsics_rt_fromref(), np.array({POINTS_PARENT.tolist()!r}))
print(json.dumps({{"px": mrcal.project(p_cam, *m.intrinsics()).tolist()}}))
"""
    )["px"]
    ours = m.project(transform_points(invert(cal.T_parent_camera), POINTS_PARENT))
    np.testing.assert_allclose(ours, px, rtol=0, atol=1e-6)


def test_mrcal_models_calwatch_reads_without_mrcal() -> None:
    """OPENCV4 (k3 = 0) and a calwatch file's own keys, without mrcal installed."""
    text = """# an older mrcal file
{
    'lens_model': 'LENSMODEL_OPENCV4',
    'intrinsics': [ 500.0, 501.0, 320.5, 240.25, -0.1, 0.02, 0.001, -0.002,],
    'extrinsics': [ 0, 0, 0, 0, 0, 0,],
    'imagersize': [ 640, 480,],
}
"""
    cal = formats.load_camera_file(text, camera_id="c")
    assert cal.intrinsics.model == "pinhole" and not cal.has_extrinsics
    np.testing.assert_array_equal(cal.intrinsics.dist, [-0.1, 0.02, 0.001, -0.002, 0.0])
    with pytest.raises(formats.InvalidCalibrationFile, match="camera id"):
        formats.load_camera_file(text)
