"""mrcal's monocular solve of given ChArUco corners, run by the system Python (mrcal 2.2, numpy 1.x).

``/usr/bin/python3 bench/mrcal_solve.py IN.npz OUT.npz``. IN holds ``obs`` (M, H, W, 3) float64:
x, y, weight per board corner (weight -1 where the corner was not detected), ``size`` (2,) int,
``spacing_m``, ``lensmodel`` (e.g. ``LENSMODEL_OPENCV5``), ``focal_px`` (the seed's focal length)
and ``grid_px`` (N, 2): pixels whose rays (N, 3) mrcal's model gives back in OUT (``rays``),
beside ``intrinsics``, ``calobject_warp_m`` (2,), ``n_outliers``, ``rms_px`` and
``worst_sigma_px`` (N,): mrcal's projection uncertainty (worst direction, 1-sigma) at the last
``n_sigma`` pixels of ``grid_px`` (all when absent; NaN elsewhere), from its own noise estimate.

The staging follows mrcal-calibrate-cameras: seed (``seed_stereographic``), then frames only,
then the core, then everything with outlier rejection and the board-warp term. mrcal 2.2's
seeding keeps every corner that is not NaN, so the (-1, -1) placeholders of undetected corners
are NaN for the seeding step only (the solve itself honours weight -1).

This file runs under another interpreter and imports nothing of Calwatch.
"""

import sys

import mrcal
import numpy as np


def main(src: str, dst: str) -> None:
    z = np.load(src)
    obs = np.array(z["obs"], dtype=float)
    W, H = (int(v) for v in z["size"])
    spacing = float(z["spacing_m"])
    lensmodel = str(z["lensmodel"])
    M = obs.shape[0]
    seed_obs = obs.copy()
    seed_obs[seed_obs[..., 2] < 0, :2] = np.nan
    idx_fc = np.column_stack([np.arange(M), np.zeros(M)]).astype(np.int32)
    core, _, frames = mrcal.seed_stereographic(
        imagersizes=[[W, H]],
        focal_estimate=float(z["focal_px"]),
        indices_frame_camera=idx_fc,
        observations=seed_obs,
        object_spacing=spacing,
    )
    n = mrcal.lensmodel_num_params(lensmodel)
    intrinsics = np.zeros((1, n))
    intrinsics[0, :4] = core[0]
    obs[obs[..., 2] < 0, :2] = -1.0
    inputs = dict(
        intrinsics=intrinsics,
        extrinsics_rt_fromref=np.zeros((0, 6)),
        frames_rt_toref=np.ascontiguousarray(frames),
        points=None,
        observations_board=obs,
        indices_frame_camintrinsics_camextrinsics=np.column_stack(
            [np.arange(M), np.zeros(M), -np.ones(M)]
        ).astype(np.int32),
        observations_point=None,
        indices_point_camintrinsics_camextrinsics=None,
        lensmodel=lensmodel,
        imagersizes=np.array([[W, H]], dtype=np.int32),
        calibration_object_spacing=spacing,
        calobject_warp=np.zeros(2),
        do_apply_regularization=True,
        verbose=False,
    )
    stages = [
        dict(
            do_optimize_intrinsics_core=False,
            do_optimize_intrinsics_distortions=False,
            do_optimize_calobject_warp=False,
            do_apply_outlier_rejection=False,
        ),
        dict(
            do_optimize_intrinsics_core=True,
            do_optimize_intrinsics_distortions=False,
            do_optimize_calobject_warp=False,
            do_apply_outlier_rejection=False,
        ),
        dict(
            do_optimize_intrinsics_core=True,
            do_optimize_intrinsics_distortions=True,
            do_optimize_calobject_warp=True,
            do_apply_outlier_rejection=True,
        ),
    ]
    stats = {}
    for flags in stages:
        stats = mrcal.optimize(
            **inputs, do_optimize_frames=True, do_optimize_extrinsics=True, **flags
        )
    grid = np.array(z["grid_px"], dtype=float)
    rays = mrcal.unproject(grid, lensmodel, inputs["intrinsics"][0], normalize=True)
    model = mrcal.cameramodel(
        optimization_inputs=dict(
            inputs, do_optimize_frames=True, do_optimize_extrinsics=True, **stages[-1]
        ),
        icam_intrinsics=0,
    )
    n_sigma = int(z["n_sigma"]) if "n_sigma" in z.files else len(grid)
    sigma = np.full(len(grid), np.nan)
    try:
        sigma[len(grid) - n_sigma :] = mrcal.projection_uncertainty(
            rays[len(grid) - n_sigma :], model=model, what="worstdirection-stdev"
        )
    except Exception as e:  # the figure is optional; say why it is absent
        sys.stderr.write(f"mrcal projection_uncertainty failed: {e}\n")
    np.savez(
        dst,
        intrinsics=inputs["intrinsics"][0],
        calobject_warp_m=np.asarray(inputs["calobject_warp"], dtype=float),
        n_outliers=int(np.sum(obs[..., 2] < 0) - np.sum(z["obs"][..., 2] < 0)),
        rms_px=float(stats.get("rms_reproj_error__pixels", np.nan)),
        rays=np.asarray(rays, dtype=float),
        worst_sigma_px=np.asarray(sigma, dtype=float),
    )


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
