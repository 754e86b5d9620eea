"""The renderer: what a camera of a ``Scene`` sees, by inverse mapping.

For every pixel the ray through its centre is known once per camera (``rays.ray_map``). Each
planar target (board, tags) is a homography away from those rays: normalised (x, y, 1) maps to
the target plane as ``inv([r1 r2 t])`` and on to texels through the texture's affine map, so a
frame costs one ``cv2.perspectiveTransform`` and one ``cv2.remap`` per target, over the target's
bounding box only. The texture level is chosen per 16 x 16-sample block of a target so that a
texel is at most one sample wide there, which makes bilinear sampling an area integral over the
pixel (no aliasing of edges) without blurring the rest of a target whose footprint varies a lot
across the image (a board running into a fisheye's rim).
Where two targets' boxes overlap, a depth buffer keeps the nearest plane. Then: optics blur,
vignetting, the camera's response and sensor noise, and 8-bit quantisation.

Determinism: textures come from ``scene.texture_seed``; noise only from the ``rng`` passed in
(it seeds OpenCV's thread-local generator for ``cv2.randn``), so one seed gives one image,
byte for byte.
"""

from __future__ import annotations

import threading
import zlib
from collections import OrderedDict
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.geometry import interpolate_poses, invert
from service.sim.rays import RayMap, ray_map
from service.sim.scene import Scene
from service.sim.textures import Texture, backdrop, board_texture, table_texture, tag_texture
from service.vision.camera import CameraModel

Array = NDArray[np.float64]
Image8 = NDArray[np.uint8]

_OUTSIDE = np.float32(-1e6)  # a texel coordinate that no texture contains
_FOOTPRINT_GRID = 10
#: (2, G*G) unit-square grid where a target's texel footprint is sampled
_GRID_01 = np.stack([a.ravel() for a in np.meshgrid(*[np.linspace(0.0, 1.0, _FOOTPRINT_GRID)] * 2)])
_MAX_BLUR_SAMPLES = 24
#: Samples per side of the blocks that get their own mip level (``_tile_levels``).
_LEVEL_TILE = 16
#: Per-channel gains (B, G, R) for colour output: a slightly warm white balance.
_COLOUR_GAINS = np.array([0.93, 1.0, 1.04], np.float32)


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class _Sheet:
    texture: Texture
    T_cam_sheet: Array
    front_sign: float  # +1: the printed face looks along +z of the sheet frame (tags), -1: board


def _sheets(scene: Scene, T_base_cam: Array, T_base_ee: Array, t_s: float) -> list[_Sheet]:
    T_cam_base = invert(T_base_cam)
    out: list[_Sheet] = []
    if scene.board is not None:
        out.append(
            _Sheet(
                texture=board_texture(scene.board.spec, scene.board.margin_squares),
                T_cam_sheet=T_cam_base @ scene.T_base_board(T_base_ee),
                front_sign=-1.0,
            )
        )
    for tag in scene.tags:
        out.append(
            _Sheet(
                texture=tag_texture(tag.family, tag.tag_id, tag.size_m),
                T_cam_sheet=T_cam_base @ scene.T_base_tag(tag.tag_id, T_base_ee, t_s),
                front_sign=1.0,
            )
        )
    return out


def _plane_homography(T_cam_sheet: Array) -> Array:
    """(3, 3) normalised ray (x, y, 1) -> sheet-plane (x_m, y_m, 1) * (1 / depth)."""
    G = np.column_stack([T_cam_sheet[:3, 0], T_cam_sheet[:3, 1], T_cam_sheet[:3, 3]])
    return np.asarray(np.linalg.inv(G), dtype=np.float64)


def _level_matrix(level: int) -> Array:
    """Level-0 edge-convention texels -> level-L centre-convention texels (what remap wants)."""
    s = 0.5**level
    return np.array([[s, 0.0, -0.5], [0.0, s, -0.5], [0.0, 0.0, 1.0]])


def _apply_H(H: Array, xy: NDArray[np.float32]) -> Array:
    p = xy.reshape(-1, 2).astype(np.float64) @ H[:, :2].T + H[:, 2]
    return p[:, :2] / p[:, 2:3]


def _choose_level(
    tex: Texture, H0: Array, rays: RayMap, roi_s: tuple[int, int, int, int], quantile: float
) -> int:
    """The coarsest mip level whose texels are no wider than one sample over the target."""
    x0, y0, x1, y1 = roi_s
    if x1 - x0 < 2 or y1 - y0 < 2:
        return 0
    g = _GRID_01
    gx = (x0 + g[0] * (x1 - 2 - x0)).astype(np.intp)
    gy = (y0 + g[1] * (y1 - 2 - y0)).astype(np.intp)
    uv = _apply_H(H0, rays.xy[gy, gx])
    du = _apply_H(H0, rays.xy[gy, gx + 1]) - uv
    dv = _apply_H(H0, rays.xy[gy + 1, gx]) - uv
    f = np.maximum(np.hypot(du[:, 0], du[:, 1]), np.hypot(dv[:, 0], dv[:, 1]))
    w, h = tex.size_px
    inside = (uv[:, 0] >= 0) & (uv[:, 0] <= w) & (uv[:, 1] >= 0) & (uv[:, 1] <= h) & np.isfinite(f)
    if rays.valid is not None:
        inside &= rays.valid[gy, gx]
    vals = f[inside] if np.any(inside) else f[np.isfinite(f)]
    if vals.size == 0:
        return 0
    f_max = float(np.quantile(vals, quantile))
    if f_max <= 1.0:
        return 0
    return int(min(len(tex.levels) - 1, np.ceil(np.log2(f_max))))


def _tile_levels(
    coords0: NDArray[np.float32],
    valid: NDArray[np.bool_] | None,
    n_levels: int,
    tile: int = _LEVEL_TILE,
) -> NDArray[np.int8]:
    """(h, w) mip level per sample: per ``tile`` x ``tile`` block, the finest level whose
    texels are no wider than one sample at any of the block's corners.

    ``coords0``: (h, w, 2) level-0 texel coordinates of the samples. A target seen through a
    wide lens spans footprints that differ many times over (small at the centre, large where the
    board runs into the fisheye's rim): one level per target, chosen for its largest footprint,
    blurs the rest of the board beyond detection.
    """
    h, w = coords0.shape[:2]
    gy = np.unique(np.append(np.arange(0, h, tile), h - 1))
    gx = np.unique(np.append(np.arange(0, w, tile), w - 1))
    y1 = np.minimum(gy + 1, h - 1)
    x1 = np.minimum(gx + 1, w - 1)
    c = coords0[np.ix_(gy, gx)].astype(np.float64)
    du = coords0[np.ix_(gy, x1)] - c
    dv = coords0[np.ix_(y1, gx)] - c
    # at the last row / column the neighbour is the sample itself: use the one before
    du[:, x1 == gx] = (c - coords0[np.ix_(gy, np.maximum(gx - 1, 0))])[:, x1 == gx]
    dv[y1 == gy, :] = (c - coords0[np.ix_(np.maximum(gy - 1, 0), gx)])[y1 == gy, :]
    f = np.maximum(np.hypot(du[..., 0], du[..., 1]), np.hypot(dv[..., 0], dv[..., 1]))
    ok = np.isfinite(f) & (np.abs(c[..., 0]) < 1e5) & (np.abs(c[..., 1]) < 1e5)
    if valid is not None:
        ok &= valid[np.ix_(gy, gx)]
    with np.errstate(divide="ignore", invalid="ignore"):
        lv = np.where(ok, np.ceil(np.log2(np.maximum(f, 1.0))), -1.0)
    lv = np.minimum(lv, n_levels - 1)
    # a block takes the coarsest level among its four corners (texels never wider than a sample)
    blk = np.maximum.reduce([lv[:-1, :-1], lv[1:, :-1], lv[:-1, 1:], lv[1:, 1:]])
    if blk.size == 0:
        blk = lv[:1, :1]
    fallback = float(blk.max()) if np.any(blk >= 0) else 0.0
    blk = np.where(blk < 0, fallback, blk).astype(np.int8)
    # block i covers samples [gy[i], gy[i + 1]); the last block also takes the last row/col
    ry = np.diff(np.append(gy[: blk.shape[0]], h))
    rx = np.diff(np.append(gx[: blk.shape[1]], w))
    return np.repeat(np.repeat(blk, ry, axis=0), rx, axis=1)


def _level_coords(coords0: NDArray[np.float32], level: int) -> NDArray[np.float32]:
    """Level-0 centre-convention texel coordinates -> level ``level``'s."""
    if level == 0:
        return coords0
    s = np.float32(0.5**level)
    out = coords0 + np.float32(0.5)
    out *= s
    out -= np.float32(0.5)
    return out


@lru_cache(maxsize=128)
def _outline(tex: Texture) -> Array:
    return tex.outline_m(8)


def _roi(model: CameraModel, sheet: _Sheet) -> tuple[tuple[int, int, int, int] | None, bool]:
    """Native-pixel box (x0, y0, x1, y1) that holds the sheet, and whether it crosses z = 0."""
    q = _outline(sheet.texture)
    p = q @ sheet.T_cam_sheet[:3, :3].T + sheet.T_cam_sheet[:3, 3]
    if np.any(p[:, 2] <= 1e-6):
        if np.all(p[:, 2] <= 1e-6):
            return None, True
        return (0, 0, model.width, model.height), True
    px = model.project(p)
    px = px[np.all(np.isfinite(px), axis=1)]
    if len(px) == 0:
        return None, False
    # a sampled border under distortion may bulge between samples: pad by a few pixels
    x0 = max(0, int(np.floor(px[:, 0].min())) - 3)
    y0 = max(0, int(np.floor(px[:, 1].min())) - 3)
    x1 = min(model.width, int(np.ceil(px[:, 0].max())) + 4)
    y1 = min(model.height, int(np.ceil(px[:, 1].max())) + 4)
    if x1 <= x0 or y1 <= y0:
        return None, False
    return (x0, y0, x1, y1), False


def _overlaps(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


_background_lock = threading.Lock()
_background_cache: OrderedDict[tuple[object, ...], Image8] = OrderedDict()


def _background(scene: Scene, camera_id: str, model: CameraModel, T_base_cam: Array) -> Image8:
    """(H, W) uint8 backdrop plus table as this camera sees them (cached: a fixed camera sees
    the same background every frame). The caller must copy it before drawing on it."""
    key = (
        _camera_seed(scene, camera_id),
        scene.table_z_m,
        model.model,
        model.width,
        model.height,
        model.K.tobytes(),
        model.dist.tobytes(),
        T_base_cam.tobytes(),
    )
    with _background_lock:
        hit = _background_cache.get(key)
        if hit is not None:
            _background_cache.move_to_end(key)
            return hit
    canvas = backdrop(_camera_seed(scene, camera_id), model.width, model.height).copy()
    _draw_table(canvas, scene, model, T_base_cam)
    canvas.flags.writeable = False  # shared through the cache; callers copy it
    with _background_lock:
        _background_cache[key] = canvas
        while len(_background_cache) > 8:
            _background_cache.popitem(last=False)
    return canvas


@lru_cache(maxsize=16)
def _half_rays(rays: RayMap) -> NDArray[np.float32]:
    """(H/2, W/2, 2) rays through the centres of 2x2 pixel blocks (block means of ``rays``)."""
    h, w = rays.xy.shape[:2]
    return np.asarray(
        cv2.resize(rays.xy, (w // 2, h // 2), interpolation=cv2.INTER_AREA), np.float32
    )


def _draw_table(canvas: Image8, scene: Scene, model: CameraModel, T_base_cam: Array) -> None:
    """The table plane z = table_z_m of base. Its texture is smooth, so when no pixel looks
    above the horizon it is rendered at half resolution and upsampled (4x fewer samples)."""
    if scene.table_z_m is None:
        return
    rays = ray_map(model, 1)
    tex = table_texture(scene.texture_seed)
    T_base_table = np.eye(4)
    T_base_table[2, 3] = scene.table_z_m
    T_cam_table = invert(T_base_cam) @ T_base_table
    if (invert(T_cam_table) @ np.array([0.0, 0.0, 0.0, 1.0]))[2] <= 0:
        return  # camera under the table
    Ginv = _plane_homography(T_cam_table)
    H0 = tex.A_tex_m @ Ginv
    # 1 / depth is affine in the ray, so its extremes over the image lie at the corners of the
    # rays' bounding box: when all four are positive, no pixel looks above the horizon.
    x0, y0, x1, y1 = rays.xy_bounds
    corners = np.array([[x0, y0, 1.0], [x1, y0, 1.0], [x0, y1, 1.0], [x1, y1, 1.0]]) @ Ginv[2]
    everywhere = bool(np.all(corners > 0)) and rays.valid is None
    half = everywhere and model.width % 2 == 0 and model.height % 2 == 0
    xy = _half_rays(rays) if half else rays.xy
    # quantile 0.9: most of the table gets texels no wider than a sample (no moire)
    level = _choose_level(tex, H0, rays, (0, 0, model.width, model.height), 0.9) + int(half)
    level = min(level, len(tex.levels) - 1)
    coords = cv2.perspectiveTransform(xy, _level_matrix(level) @ H0)
    img = cv2.remap(
        tex.levels[level], coords, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101
    )
    if half:
        canvas[...] = cv2.resize(img, (model.width, model.height), interpolation=cv2.INTER_LINEAR)
        return
    if everywhere:
        canvas[...] = img
        return
    invd = xy[..., 0] * np.float32(Ginv[2, 0]) + xy[..., 1] * np.float32(Ginv[2, 1])
    invd += np.float32(Ginv[2, 2])
    hit = invd > 0
    if rays.valid is not None:
        hit &= rays.valid
    np.copyto(canvas, img, where=hit)


def _draw_sheets(canvas: Image8, sheets: list[_Sheet], model: CameraModel, ss: int) -> None:
    rays = ray_map(model, ss)
    todo: list[tuple[_Sheet, tuple[int, int, int, int], bool]] = []
    for sh in sheets:
        cam_in_sheet = invert(sh.T_cam_sheet)[:3, 3]
        if cam_in_sheet[2] * sh.front_sign <= 1e-6:
            continue  # looking at the back of the sheet, or edge-on (within a micrometre)
        roi, crosses = _roi(model, sh)
        if roi is not None:
            todo.append((sh, roi, crosses))
    zbuf: NDArray[np.float32] | None = None
    for i, (sh, roi, crosses) in enumerate(todo):
        overlap = any(_overlaps(roi, r) for j, (_, r, _) in enumerate(todo) if j != i)
        x0, y0, x1, y1 = roi
        roi_s = (x0 * ss, y0 * ss, x1 * ss, y1 * ss)
        xy = rays.xy[roi_s[1] : roi_s[3], roi_s[0] : roi_s[2]]
        Ginv = _plane_homography(sh.T_cam_sheet)
        H0 = sh.texture.A_tex_m @ Ginv
        coords = np.asarray(cv2.perspectiveTransform(xy, _level_matrix(0) @ H0), np.float32)
        masked = rays.valid is not None
        valid_roi = (
            rays.valid[roi_s[1] : roi_s[3], roi_s[0] : roi_s[2]] if rays.valid is not None else None
        )
        if crosses or overlap:
            invd = xy[..., 0] * np.float32(Ginv[2, 0]) + xy[..., 1] * np.float32(Ginv[2, 1])
            invd += np.float32(Ginv[2, 2])
            keep = invd > 0
            if overlap:
                if zbuf is None:
                    zbuf = np.zeros(rays.xy.shape[:2], np.float32)
                th, tw = sh.texture.levels[0].shape
                inside = (
                    (coords[..., 0] >= 0)
                    & (coords[..., 0] <= tw - 1)
                    & (coords[..., 1] >= 0)
                    & (coords[..., 1] <= th - 1)
                )
                zroi = zbuf[roi_s[1] : roi_s[3], roi_s[0] : roi_s[2]]
                keep &= invd > zroi
                np.copyto(zroi, invd, where=keep & inside)
            coords[~keep] = _OUTSIDE
        if masked:
            assert valid_roi is not None
            coords[~valid_roi] = _OUTSIDE
        levels = _tile_levels(coords, valid_roi, len(sh.texture.levels))
        used = np.unique(levels)
        passes: list[tuple[Image8, NDArray[np.float32]]] = []
        for lv in used.tolist():
            c = _level_coords(coords, lv)
            if len(used) > 1:
                c = c.copy() if lv == 0 else c
                c[levels != lv] = _OUTSIDE
            passes.append((sh.texture.levels[lv], c))
        if ss == 1:
            for tex, c in passes:
                cv2.remap(
                    tex,
                    c,
                    None,
                    cv2.INTER_LINEAR,
                    dst=canvas[y0:y1, x0:x1],
                    borderMode=cv2.BORDER_TRANSPARENT,
                )
        else:
            patch = cv2.resize(
                canvas[y0:y1, x0:x1], None, fx=ss, fy=ss, interpolation=cv2.INTER_NEAREST
            )
            for tex, c in passes:
                cv2.remap(
                    tex, c, None, cv2.INTER_LINEAR, dst=patch, borderMode=cv2.BORDER_TRANSPARENT
                )
            canvas[y0:y1, x0:x1] = cv2.resize(
                patch, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA
            )


def _camera_seed(scene: Scene, camera_id: str) -> int:
    return (scene.texture_seed * 1_000_003 + zlib.crc32(camera_id.encode())) % (2**31)


def render_radiance(scene: Scene, camera_id: str, T_base_ee: ArrayLike, t_s: float) -> Image8:
    """(H, W) uint8 the ideal, noise-free and unblurred image: print reflectance x 255.

    The true pose and intrinsics at robot time ``t_s`` are used (perturbations applied).
    """
    T_be = np.asarray(T_base_ee, dtype=np.float64).reshape(4, 4)
    model = scene.camera_model(camera_id, t_s)
    T_base_cam = scene.T_base_camera(camera_id, T_be, t_s)
    canvas = _background(scene, camera_id, model, T_base_cam).copy()
    _draw_sheets(canvas, _sheets(scene, T_base_cam, T_be, t_s), model, scene.imaging.supersample)
    return canvas


@lru_cache(maxsize=16)
def _gain(
    width: int, height: int, cx: float, cy: float, vignetting: float, span_dn: float
) -> NDArray[np.float32]:
    """(H, W) radiance -> DN above black: ``span_dn`` at the principal point, falling
    quadratically in radius to (1 - vignetting) x ``span_dn`` at the farthest corner."""
    u = np.arange(width, dtype=np.float32) - np.float32(cx)
    v = np.arange(height, dtype=np.float32) - np.float32(cy)
    r2 = u[None, :] ** 2 + v[:, None] ** 2
    return np.asarray(span_dn * (1.0 - vignetting * r2 / r2.max()), dtype=np.float32)


def _blur_samples(scene: Scene, camera_id: str, T0: Array, T1: Array, t_s: float) -> int:
    """Enough sub-exposures that the image moves at most half a pixel between two of them
    (judged by the projected centres of the targets)."""
    model = scene.camera_model(camera_id, t_s)
    pts = []
    for T in (T0, T1):
        T_cam_base = invert(scene.T_base_camera(camera_id, T, t_s))
        cen = [np.zeros(3)]
        if scene.board is not None:
            cen.append(scene.T_base_board(T)[:3, 3])
        cen += [scene.T_base_tag(t.tag_id, T, t_s)[:3, 3] for t in scene.tags]
        c = np.array(cen[1:] or cen)
        pts.append(model.project(c @ T_cam_base[:3, :3].T + T_cam_base[:3, 3]))
    d = np.linalg.norm(pts[1] - pts[0], axis=1)
    d = d[np.isfinite(d)]
    move = float(d.max()) if d.size else 0.0
    if move < 0.25:
        return 1  # the image moves less than a quarter pixel: one exposure at mid-time
    return int(np.clip(np.ceil(move / 0.5) + 1, 2, _MAX_BLUR_SAMPLES))


def render_frame(
    scene: Scene,
    camera_id: str,
    T_base_ee: ArrayLike,
    t_s: float,
    rng: np.random.Generator,
    *,
    T_base_ee_end: ArrayLike | None = None,
) -> NDArray[np.uint8]:
    """What ``camera_id`` records at robot time ``t_s`` with the end effector at ``T_base_ee``.

    Returns (H, W) uint8 gray, or (H, W, 3) uint8 BGR when ``scene.imaging.colour``. With
    ``scene.imaging.exposure_s`` > 0 and ``T_base_ee_end`` (the pose at exposure end) given,
    the exposure is integrated over poses interpolated between the two (motion blur); the
    perturbations are evaluated over the exposure too. Noise comes from ``rng`` only.
    """
    im = scene.imaging
    T0 = np.asarray(T_base_ee, dtype=np.float64).reshape(4, 4)
    if im.exposure_s > 0 and T_base_ee_end is not None:
        T1 = np.asarray(T_base_ee_end, dtype=np.float64).reshape(4, 4)
        n = _blur_samples(scene, camera_id, T0, T1, t_s)
        acc: NDArray[np.float32] | None = None
        for a in np.linspace(0.0, 1.0, n) if n > 1 else [0.5]:
            T = interpolate_poses([0.0, 1.0], np.stack([T0, T1]), [a])[0]
            r = render_radiance(scene, camera_id, T, t_s + a * im.exposure_s).astype(np.float32)
            acc = r if acc is None else acc + r
        assert acc is not None
        rad = acc * np.float32(1.0 / (255.0 * n))
    else:
        rad = render_radiance(scene, camera_id, T0, t_s).astype(np.float32) * np.float32(1 / 255)
    model = scene.camera_model(camera_id, t_s)
    if im.blur_sigma_px > 0:
        rad = np.asarray(cv2.GaussianBlur(rad, (0, 0), im.blur_sigma_px), dtype=np.float32)
    gain = _gain(
        model.width,
        model.height,
        model.cx,
        model.cy,
        im.vignetting,
        im.white_level_dn - im.black_level_dn,
    )
    black = np.float32(im.black_level_dn)
    if im.colour:
        dn = np.asarray(cv2.merge([rad * gain * g + black for g in _COLOUR_GAINS]), np.float32)
    else:
        dn = np.asarray(cv2.multiply(rad, gain), np.float32)
        dn += black
    if im.read_noise_dn > 0 or im.shot_noise_gain > 0:
        sigma = dn * np.float32(im.shot_noise_gain)
        sigma += np.float32(im.read_noise_dn**2)
        cv2.sqrt(sigma, dst=sigma)
        noise = np.empty_like(dn)
        cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
        cv2.randn(noise, np.zeros(1), np.ones(1))
        cv2.multiply(noise, sigma, dst=noise)
        dn += noise
    # rounds to nearest and saturates to 0..255 in one pass
    return np.asarray(cv2.add(dn, np.zeros_like(dn), dtype=cv2.CV_8U), dtype=np.uint8)
