"""Every pixel's viewing ray, computed once per camera model through its distortion.

A ray is stored as undistorted normalised coordinates (x/z, y/z): the ray through pixel centre
(u, v) is (x, y, 1) in the camera frame. The inversion starts from OpenCV's iterative
undistortion and is polished by Newton steps on the forward model until every ray projects
back onto its pixel centre within 1e-9 px; pixels whose round trip still misses by more than
``MAX_ROUNDTRIP_PX`` (a lens model that folds over at the image corners, fisheye rays beyond
90 degrees) are marked invalid and render as background.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from service.vision.camera import CameraModel

Array = NDArray[np.float64]
#: Largest accepted |project(normalize(px)) - px| for a pixel's ray.
MAX_ROUNDTRIP_PX = 1e-3
_CACHE_SIZE = 12


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class RayMap:
    """Rays of one camera at ``supersample`` x its resolution.

    xy: (H * s, W * s, 2) float32 normalised coordinates of each sample's centre; sample (i, j)
    sits at native pixel ((j + 0.5) / s - 0.5, (i + 0.5) / s - 0.5).
    valid: (H * s, W * s) bool, or None when every ray inverted within ``MAX_ROUNDTRIP_PX``.
    max_roundtrip_px: the worst round-trip error over the valid rays.
    """

    xy: NDArray[np.float32]
    valid: NDArray[np.bool_] | None
    max_roundtrip_px: float
    supersample: int
    xy_bounds: tuple[float, float, float, float]  # (x_min, y_min, x_max, y_max) over all rays


def _key(model: CameraModel, supersample: int, with_K: bool) -> tuple[object, ...]:
    k: tuple[object, ...] = (
        model.model,
        model.width,
        model.height,
        model.dist.tobytes(),
        supersample,
    )
    return (*k, model.K.tobytes()) if with_K else k


_lock = threading.Lock()
#: key -> (model, rays, computed directly rather than resampled from another map)
_cache: OrderedDict[tuple[object, ...], tuple[CameraModel, RayMap, bool]] = OrderedDict()


def _sample_grid(model: CameraModel, s: int) -> tuple[Array, Array]:
    u = (np.arange(model.width * s) + 0.5) / s - 0.5
    v = (np.arange(model.height * s) + 0.5) / s - 0.5
    return np.meshgrid(u, v)  # each (H*s, W*s)


def project_normalized(model: CameraModel, xy: Array) -> Array:
    """(N, 2) undistorted normalised rays -> (N, 2) pixels: OpenCV's distortion models in
    plain numpy (``cv2.projectPoints`` always computes Jacobians, ~10x slower for a full
    image). Must equal ``model.project`` to ~1e-9 px (tested)."""
    x, y = xy[:, 0], xy[:, 1]
    d = model.dist
    if model.model == "fisheye":
        r = np.hypot(x, y)
        th = np.arctan(r)
        t2 = th * th
        thd = th * (1 + t2 * (d[0] + t2 * (d[1] + t2 * (d[2] + t2 * d[3]))))
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.where(r > 1e-12, thd / r, 1.0)
        xd, yd = x * s, y * s
    else:
        k1, k2, p1, p2, k3 = d[:5]
        k4, k5, k6 = d[5:8] if model.model == "rational" else (0.0, 0.0, 0.0)
        r2 = x * x + y * y
        radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    K = model.K
    return np.column_stack([K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]])


def _newton_step(model: CameraModel, xy: Array, px: Array) -> tuple[Array, Array]:
    """One Newton step of project(x, y, 1) = px; returns the new rays and their errors."""
    h = 1e-6
    f0 = project_normalized(model, xy)
    fx = project_normalized(model, xy + np.array([h, 0.0]))
    fy = project_normalized(model, xy + np.array([0.0, h]))
    J = np.stack([(fx - f0) / h, (fy - f0) / h], axis=2)  # (N, 2, 2): d px / d (x, y)
    r = px - f0
    det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        dx = (J[:, 1, 1] * r[:, 0] - J[:, 0, 1] * r[:, 1]) / det
        dy = (-J[:, 1, 0] * r[:, 0] + J[:, 0, 0] * r[:, 1]) / det
    new = xy + np.column_stack([dx, dy])
    err = np.linalg.norm(project_normalized(model, new) - px, axis=1)
    old = np.linalg.norm(r, axis=1)
    keep = ~(err < old)  # a step that does not help leaves the ray as it was
    new[keep] = xy[keep]
    err[keep] = old[keep]
    return new, err


def _initial_rays(model: CameraModel, px: Array) -> Array:
    """A few iterations of OpenCV's undistortion: the starting point of the Newton polish."""
    pts = px.reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 10, 1e-9)
    if model.model == "fisheye":
        n = cv2.fisheye.undistortPoints(pts, model.K, model.dist.reshape(1, 4), criteria=crit)
    else:
        n = cv2.undistortPoints(pts, model.K, model.dist, None, None, None, crit)
    return np.asarray(n, dtype=np.float64).reshape(-1, 2)


def _compute(model: CameraModel, s: int) -> RayMap:
    uu, vv = _sample_grid(model, s)
    px = np.column_stack([uu.ravel(), vv.ravel()])
    xy = _initial_rays(model, px)  # (N, 2)
    ok = np.all(np.isfinite(xy), axis=1)
    err = np.full(len(px), np.inf)
    err[ok] = np.linalg.norm(project_normalized(model, xy[ok]) - px[ok], axis=1)
    # OpenCV's fixed-point undistortion converges slowly where distortion is strong: polish
    # the rays with Newton steps on project(x, y) = px (numerical 2x2 Jacobian).
    for _ in range(8):
        bad = np.flatnonzero(ok & ~(err <= 1e-9))
        if bad.size == 0:
            break
        xy[bad], err[bad] = _newton_step(model, xy[bad], px[bad])
    ok &= np.isfinite(err)
    good = ok & (err <= MAX_ROUNDTRIP_PX)
    if model.model == "fisheye":
        # Beyond about 90 degrees (x, y, 1) cannot represent the ray.
        good &= np.hypot(xy[:, 0], xy[:, 1]) < 50.0
    xy[~good] = 0.0
    shape = (model.height * s, model.width * s)
    xy32 = xy.astype(np.float32)
    # what the renderer uses is the float32 ray: report its round trip (~1e-4 px at f ~ 1000)
    err32 = np.linalg.norm(
        project_normalized(model, xy32[good].astype(np.float64)) - px[good], axis=1
    )
    lo, hi = xy32.min(axis=0), xy32.max(axis=0)
    return RayMap(
        xy_bounds=(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])),
        xy=np.ascontiguousarray(xy32.reshape(*shape, 2)),
        valid=None if bool(np.all(good)) else good.reshape(shape),
        max_roundtrip_px=float(err32.max()) if err32.size else float("inf"),
        supersample=s,
    )


def _bilinear(field: NDArray[np.float32], mx: Array, my: Array) -> NDArray[np.float32]:
    """(H, W, 2) ``field`` sampled at (mx, my) with exact float64 weights (``cv2.remap``
    quantises positions to 1/32 pixel, which would cost 0.02 px of ray accuracy)."""
    h, w = field.shape[:2]
    x0 = np.clip(np.floor(mx).astype(np.intp), 0, w - 2)
    y0 = np.clip(np.floor(my).astype(np.intp), 0, h - 2)
    fx = (mx - x0)[..., None]
    fy = (my - y0)[..., None]
    f = field.astype(np.float64)
    top = f[y0, x0] * (1 - fx) + f[y0, x0 + 1] * fx
    bottom = f[y0 + 1, x0] * (1 - fx) + f[y0 + 1, x0 + 1] * fx
    return np.asarray(top * (1 - fy) + bottom * fy, dtype=np.float32)


def _bilinear_separable(field: NDArray[np.float32], mx: Array, my: Array) -> NDArray[np.float32]:
    """``_bilinear`` for a grid whose sample columns are ``mx`` (W',) and rows ``my`` (H',)."""
    h, w = field.shape[:2]
    x0 = np.clip(np.floor(mx).astype(np.intp), 0, w - 2)
    y0 = np.clip(np.floor(my).astype(np.intp), 0, h - 2)
    fx = (mx - x0)[None, :, None]
    fy = (my - y0)[:, None, None]
    f = field.astype(np.float64)
    cols = np.take(f, x0, axis=1) * (1 - fx) + np.take(f, x0 + 1, axis=1) * fx  # (H, W', 2)
    out = np.take(cols, y0, axis=0) * (1 - fy) + np.take(cols, y0 + 1, axis=0) * fy
    return np.asarray(out, dtype=np.float32)


def _rescaled(base_model: CameraModel, base: RayMap, model: CameraModel) -> RayMap | None:
    """The same lens with another K (a focal drift): resample the base map at the pixels where
    the new K puts each distorted normalised coordinate. The field is smooth, so bilinear
    interpolation of it is accurate to far below a micro-radian. None when the new view
    reaches beyond the base map (a wider view): then the rays must be computed afresh."""
    s = base.supersample
    uu, vv = _sample_grid(model, s)
    Kb, Kn = base_model.K, model.K
    xd = (uu - Kn[0, 2] - Kn[0, 1] * (vv - Kn[1, 2]) / Kn[1, 1]) / Kn[0, 0]
    yd = (vv - Kn[1, 2]) / Kn[1, 1]
    ub = Kb[0, 0] * xd + Kb[0, 1] * yd + Kb[0, 2]
    vb = Kb[1, 1] * yd + Kb[1, 2]
    # back to sample indices of the base map
    mx = (ub + 0.5) * s - 0.5
    my = (vb + 0.5) * s - 0.5
    h, w = base.xy.shape[:2]
    inside = (mx >= 0) & (mx <= w - 1) & (my >= 0) & (my <= h - 1)
    if not bool(np.all(inside)):
        return None
    if Kb[0, 1] == 0.0 and Kn[0, 1] == 0.0:
        # no skew: base column depends on u only and base row on v only (separable)
        xy = _bilinear_separable(base.xy, mx[0], my[:, 0])
    else:
        xy = _bilinear(base.xy, mx, my)
    valid = None
    if base.valid is not None:
        v8 = cv2.remap(base.valid.astype(np.uint8), mx, my, cv2.INTER_NEAREST)
        valid = None if bool(np.all(v8 > 0)) else v8 > 0
    # measured round trip on every 7th ray (the interpolated map is checked, not assumed)
    sub = xy.reshape(-1, 2)[::7].astype(np.float64)
    px = np.column_stack([uu.ravel()[::7], vv.ravel()[::7]])
    ok = np.ones(len(sub), bool) if valid is None else valid.ravel()[::7]
    err = np.linalg.norm(project_normalized(model, sub[ok]) - px[ok], axis=1)
    lo, hi = xy.reshape(-1, 2).min(axis=0), xy.reshape(-1, 2).max(axis=0)
    return RayMap(
        xy_bounds=(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])),
        xy=np.ascontiguousarray(xy),
        valid=valid,
        max_roundtrip_px=float(err.max()) if err.size else float("inf"),
        supersample=s,
    )


def ray_map(model: CameraModel, supersample: int = 1) -> RayMap:
    """The (cached) rays of ``model`` at ``supersample`` samples per pixel per axis.

    The first call per lens costs one full undistortion (about a second at 1280x720); a later
    call with only K changed (a focal drift) resamples the cached map instead.
    """
    if supersample < 1:
        raise ValueError("supersample must be >= 1")
    key = _key(model, supersample, with_K=True)
    with _lock:  # renders may run in several threads (capture workers)
        hit = _cache.get(key)
        if hit is not None:
            _cache.move_to_end(key)
            return hit[1]
        lens = _key(model, supersample, with_K=False)
        base = next((v for k, v in _cache.items() if k[:-1] == lens and v[2]), None)
        rays = _rescaled(base[0], base[1], model) if base is not None else None
        exact = rays is None
        if rays is None:
            rays = _compute(model, supersample)
        _cache[key] = (model, rays, exact)
        while len(_cache) > _CACHE_SIZE:
            _cache.popitem(last=False)
        return rays
