"""Printed targets as mip-mapped textures, and the random textures of the background.

A texture maps the target's plane to texels through ``A_tex_m`` (3, 3): target-plane metres
(x, y, 1) -> level-0 texel coordinates (u, v, 1) in *edge* convention (texel i covers [i, i+1)).
Level L of the pyramid is level 0 area-averaged by 2**L, so a level-L texel covers exactly
2**L x 2**L level-0 texels; every size below is a multiple of 2**MAX_LEVELS for that reason.
Sampling a level whose texels are about one image pixel wide with bilinear interpolation gives
each pixel (close to) the area integral of the print over its footprint, which is what keeps
rendered corners within a few hundredths of a pixel of the truth.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

from service.vision.targets import APRILTAG_FAMILIES, CharucoSpec, aruco_dictionary

Array = NDArray[np.float64]
Image8 = NDArray[np.uint8]

#: Level-0 texels per chessboard square and per AprilTag cell (powers of two keep mip edges aligned).
BOARD_SQUARE_TEXELS = 256
TAG_CELL_TEXELS = 64
#: White quiet zone around a tag, in cells of its 8-cell black-bordered code.
TAG_QUIET_CELLS = 2
#: Tag36h11 as OpenCV draws it: 6x6 data cells inside a one-cell black border.
TAG_CELLS = 8
MAX_LEVELS = 8


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class Texture:
    """A mip pyramid of one printed sheet; ``levels[0]`` is the finest (H, W) uint8 image."""

    levels: tuple[Image8, ...]
    A_tex_m: Array  # (3, 3): sheet-plane metres -> level-0 edge-convention texel coordinates

    @property
    def size_px(self) -> tuple[int, int]:
        """(width, height) of level 0."""
        h, w = self.levels[0].shape
        return w, h

    def outline_m(self, n_per_edge: int = 16) -> Array:
        """(4 * n_per_edge, 3) points along the sheet's border in its own frame (z = 0)."""
        w, h = self.size_px
        s = np.linspace(0.0, 1.0, n_per_edge, endpoint=False)
        edge = np.concatenate(
            [
                np.stack([s * w, np.zeros_like(s)], 1),
                np.stack([np.full_like(s, w), s * h], 1),
                np.stack([(1 - s) * w, np.full_like(s, h)], 1),
                np.stack([np.zeros_like(s), (1 - s) * h], 1),
            ]
        )  # (4n, 2) level-0 texel coordinates
        A_m_tex = np.linalg.inv(self.A_tex_m)
        uv1 = np.column_stack([edge, np.ones(len(edge))])
        xy = (A_m_tex @ uv1.T).T
        return np.column_stack([xy[:, :2] / xy[:, 2:3], np.zeros(len(edge))])


def _pyramid(img: Image8) -> tuple[Image8, ...]:
    levels = [np.ascontiguousarray(img)]
    while len(levels) <= MAX_LEVELS:
        h, w = levels[-1].shape
        if h % 2 or w % 2 or min(h, w) < 8:
            break
        half = cv2.resize(levels[-1], (w // 2, h // 2), interpolation=cv2.INTER_AREA)
        levels.append(np.asarray(half, dtype=np.uint8))
    for lv in levels:
        lv.flags.writeable = False  # shared through the caches
    return tuple(levels)


@lru_cache(maxsize=16)
def board_texture(spec: CharucoSpec, margin_squares: int = 1) -> Texture:
    """The ChArUco board as ``generateImage`` prints it, with a white margin of whole squares.

    The board frame (OpenCV's: origin at the board's top-left outer corner, x along squares_x,
    y down) maps to texel (margin + x * texels_per_m, margin + y * texels_per_m).
    """
    sq = BOARD_SQUARE_TEXELS
    m = margin_squares * sq
    size = (spec.squares_x * sq + 2 * m, spec.squares_y * sq + 2 * m)
    img = spec.cv_board().generateImage(size, marginSize=m, borderBits=1)
    k = sq / spec.square_length_m
    A = np.array([[k, 0.0, m], [0.0, k, m], [0.0, 0.0, 1.0]])
    return Texture(levels=_pyramid(np.asarray(img, dtype=np.uint8)), A_tex_m=A)


@lru_cache(maxsize=64)
def tag_texture(family: str, tag_id: int, size_m: float) -> Texture:
    """An AprilTag with a white quiet zone; ``size_m`` is the outer edge of its black border.

    Tag frame (API.md): origin at the centre, x right, y up as printed, so texel v grows with -y.
    """
    if family not in APRILTAG_FAMILIES:
        raise ValueError(f"unknown tag family {family!r}; known: {sorted(APRILTAG_FAMILIES)}")
    cell = TAG_CELL_TEXELS
    code = cv2.aruco.generateImageMarker(
        aruco_dictionary(family), tag_id, TAG_CELLS * cell, borderBits=1
    )
    q = TAG_QUIET_CELLS * cell
    img = cv2.copyMakeBorder(code, q, q, q, q, cv2.BORDER_CONSTANT, value=255)
    c = img.shape[0] / 2.0
    k = TAG_CELLS * cell / size_m
    A = np.array([[k, 0.0, c], [0.0, -k, c], [0.0, 0.0, 1.0]])
    return Texture(levels=_pyramid(np.asarray(img, dtype=np.uint8)), A_tex_m=A)


def _smooth_noise(
    rng: np.random.Generator, shape: tuple[int, int], scales: tuple[float, ...]
) -> Array:
    """Sum of Gaussian-filtered white noise at several scales (texels), normalised to [0, 1].

    Coarse scales are generated at a lower resolution and upsampled (a 90-texel blur over a
    full image would take seconds)."""
    h, w = shape
    out = np.zeros(shape, np.float32)
    for i, sigma in enumerate(scales):
        f = max(1, int(sigma // 3))
        small = rng.standard_normal((h // f + 2, w // f + 2), dtype=np.float32)
        small = np.asarray(cv2.GaussianBlur(small, (0, 0), sigma / f), np.float32)
        up = cv2.resize(small, ((w // f + 2) * f, (h // f + 2) * f), interpolation=cv2.INTER_LINEAR)
        out += up[:h, :w] * np.float32(sigma**0.5 / (i + 1) / (small.std() + 1e-9))
    out -= out.min()
    out /= max(float(out.max()), 1e-9)
    return out.astype(np.float64)


@lru_cache(maxsize=8)
def table_texture(seed: int, texel_m: float = 0.002, size_texels: int = 1024) -> Texture:
    """A tileable-enough wood/laminate-like grey texture for the table plane (z = 0 of base).

    Sampled with reflection beyond its edges, so the table is unbounded; origin at its centre.
    """
    rng = np.random.default_rng([seed, 101])
    shape = (size_texels, size_texels)
    base = _smooth_noise(rng, shape, (3.0, 12.0, 48.0))
    grain = cv2.GaussianBlur(
        rng.standard_normal(shape, dtype=np.float32), (0, 0), sigmaX=20.0, sigmaY=1.5
    )
    grain = (grain - grain.min()) / max(float(np.ptp(grain)), 1e-9)
    img = np.clip(255 * (0.35 + 0.3 * base + 0.15 * grain), 0, 255).astype(np.uint8)
    k = 1.0 / texel_m
    c = size_texels / 2.0
    A = np.array([[k, 0.0, c], [0.0, k, c], [0.0, 0.0, 1.0]])
    return Texture(levels=_pyramid(img), A_tex_m=A)


@lru_cache(maxsize=16)
def backdrop(seed: int, width: int, height: int) -> Image8:
    """(H, W) uint8 image-space backdrop for rays that hit nothing: smooth mid-grey clutter."""
    rng = np.random.default_rng([seed, width, height, 202])
    n = _smooth_noise(rng, (height, width), (4.0, 25.0, 90.0))
    ramp = np.linspace(0.0, 1.0, width)[None, :] * rng.uniform(-0.2, 0.2)
    img = np.clip(255 * (0.3 + 0.35 * n + ramp), 0, 255).astype(np.uint8)
    img.flags.writeable = False  # shared through the cache
    return img
