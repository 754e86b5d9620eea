"""AprilTag detector settings, and how they are chosen per tag from its expected size in pixels.

:class:`DetectorConfig` is one concrete setting of the detector. :class:`DetectionSettings` is
what a camera is configured with (``detection:`` in the rig config): ``decimate`` and
``refine_edges`` fixed or ``None`` for automatic, and each tag then gets the settings for its
expected shortest side in pixels (its reference pose projected through the calibration).

The automatic choice, measured on renders (tests/vision/test_small_tags.py: 12 frames per size,
one tag tilted up to 0.9 rad, searched in its predicted region) and on the real NASA photos
(bench/nasa_photos.py):
- quad decimation 2 finds 2 of 12 rendered tags of 16 px, 9 of 12 at 20 and 24 px, all at
  40 px; decimation 1 finds 10 of 12 at 16 px and all from 20 px, at about 4x the detector time
  of a region. On the NASA photos decimation 2 also misses tags of 29-35 px that decimation 1
  finds. So a tag expected at :data:`DECIMATE_2_MIN_SIDE_PX` or more on its shortest side is
  decoded at decimation 2 and, only if its region gives nothing, again at decimation 1; a
  smaller one goes to decimation 1 at once.
- AprilTag's own edge refinement (``refine_edges``) is needed at decimation 2 (it moves the
  corners of the half-resolution quads back to the full image), but at decimation 1 it loses
  small tags: 1 of 12 rendered 16 px tags found with it, and 43 against 46 of the 47 NASA
  reference tags. Automatic: on when decimating, off at decimation 1.
- Without AprilTag's edge refinement the quads start further off, and one pass of Calwatch's own
  edge fit leaves 0.120 px median corner error on 20 px tags; a second pass from the first's
  corners gives 0.076 px (decimation 1 with edge refinement: 0.110 px), so
  :attr:`DetectorConfig.refine_passes` is 2 there. Tags of 24 px and more, found at decimation
  2, get exactly the corners they got before these settings existed: no accuracy is traded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from service.vision.targets import APRILTAG_FAMILIES

#: A tag expected at least this many pixels on its shortest side is decoded at decimation 2
#: first (then 1 if its region gives nothing); a smaller one at decimation 1 only.
DECIMATE_2_MIN_SIDE_PX = 24.0
#: By default, the smallest tag a whole-frame search is set up to find.
DEFAULT_MIN_TAG_PX = DECIMATE_2_MIN_SIDE_PX


@dataclass(frozen=True, slots=True, kw_only=True)
class DetectorConfig:
    """How to detect a configured tag family, with one concrete setting.

    ``quad_decimate``: AprilTag's quad decimation for crops and the whole frame (2 keeps corner
    error at ~0.02 px on tags over 30 px and is ~4x faster than 1; 1 finds tags down to 16 px).
    ``refine_edges``: AprilTag's own edge refinement of its quads (needed when decimating).
    ``roi_pad_frac`` / ``roi_pad_min_px``: a predicted region is the bounding box of the expected
    corners grown by ``max(roi_pad_min_px, roi_pad_frac * side)`` on every side.
    ``max_hamming``: bit errors accepted when decoding (36h11 had 6 false detections in 421,049
    LabelMe images with up to 2 in AprilTag 2's test). ``min_decision_margin``: a floor on
    AprilTag's decision margin (0 keeps its own acceptance; the margin is reported either way).
    ``refine_corners``: re-fit the corners from the tag's edges
    (:func:`service.vision.apriltag.refine_corners`), ``refine_passes`` times, each pass from
    the previous one's corners; about 2.5x more accurate than AprilTag's own corners on rendered
    50 px tags, ~0.6 ms per tag and pass.
    """

    family: str = "tag36h11"
    quad_decimate: float = 2.0
    quad_sigma: float = 0.0
    refine_edges: bool = True
    decode_sharpening: float = 0.25
    roi_pad_frac: float = 0.5
    roi_pad_min_px: float = 24.0
    max_hamming: int = 2
    min_decision_margin: float = 0.0
    refine_corners: bool = True
    refine_passes: int = 1

    def __post_init__(self) -> None:
        if self.family not in APRILTAG_FAMILIES:
            raise ValueError(
                f"unknown tag family {self.family!r}; known: {sorted(APRILTAG_FAMILIES)}"
            )
        if not 1.0 <= self.quad_decimate <= 8.0:
            raise ValueError("quad_decimate must be within [1, 8]")
        if self.roi_pad_frac < 0 or self.roi_pad_min_px < 0:
            raise ValueError("ROI padding must be non-negative")
        if not 0 <= self.max_hamming <= 3:
            raise ValueError("max_hamming must be within [0, 3]")
        if not 1 <= self.refine_passes <= 3:
            raise ValueError("refine_passes must be 1, 2 or 3")


@dataclass(frozen=True, slots=True, kw_only=True)
class DetectionSettings:
    """A camera's detection settings; each tag gets :meth:`attempts` for its expected side.

    ``decimate``: AprilTag's quad decimation, or None to choose per tag (see the module).
    ``refine_edges``: AprilTag's edge refinement, or None for on when decimating, off at 1.
    ``min_tag_px``: the shortest side (px) a whole-frame search must find: the size assumed
    where no tag's expected size is known (a wrist camera's frame with no robot state near it,
    an ee tag without FK, tags with neither reference nor nominal pose), and the floor of the
    sizes a search for tags missing from their regions is set for (at decimation 1, a 720p
    whole-frame search costs about 4.5x one at 2, every frame a tag stays hidden). ``base``: every other detector setting (family,
    region padding, decoding limits); its decimation and edge refinement are not used.
    """

    base: DetectorConfig = field(default_factory=DetectorConfig)
    decimate: float | None = None
    refine_edges: bool | None = None
    min_tag_px: float = DEFAULT_MIN_TAG_PX

    def __post_init__(self) -> None:
        if self.decimate is not None and not 1.0 <= self.decimate <= 8.0:
            raise ValueError("decimate must be None (auto) or within [1, 8]")
        if not (math.isfinite(self.min_tag_px) and self.min_tag_px > 0):
            raise ValueError("min_tag_px must be a positive number of pixels")

    def attempts(self, side_px: float | None) -> tuple[DetectorConfig, ...]:
        """The settings to try in turn on a tag expected ``side_px`` on its shortest side.

        ``None``: no expected size (``min_tag_px`` stands for it). A region tries each until
        one finds the tag; a whole-frame search uses the first only.
        """
        side = self.min_tag_px if side_px is None or not math.isfinite(side_px) else side_px
        if self.decimate is not None:
            decimations: tuple[float, ...] = (self.decimate,)
        elif side >= DECIMATE_2_MIN_SIDE_PX:
            decimations = (2.0, 1.0)
        else:
            decimations = (1.0,)
        return tuple(self._at(d) for d in decimations)

    def whole_frame(self, sides_px: list[float | None]) -> DetectorConfig:
        """The settings of a whole-frame search for tags expected at ``sides_px`` (None: no
        expected size): the finest any of them needs, but none finer than a ``min_tag_px``
        tag's, so that a tag hidden every frame costs a bounded search."""
        sides = [
            self.min_tag_px if s is None or not math.isfinite(s) else max(s, self.min_tag_px)
            for s in sides_px
        ] or [self.min_tag_px]
        return min((self.attempts(s)[0] for s in sides), key=lambda c: c.quad_decimate)

    def _at(self, decimate: float) -> DetectorConfig:
        edges = self.refine_edges if self.refine_edges is not None else decimate > 1.0
        return replace(
            self.base, quad_decimate=decimate, refine_edges=edges, refine_passes=1 if edges else 2
        )


def shortest_side_px(corners_px: NDArray[np.float64]) -> float:
    """The shortest edge (px) of a (4, 2) quad; NaN when a corner is not finite."""
    c = np.asarray(corners_px, dtype=np.float64).reshape(4, 2)
    return float(np.min(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1)))
