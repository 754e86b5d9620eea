"""Encoded frames: what kind they are and how large, from the header, before any decoding."""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from service.errors import ImageSizeMismatch, InvalidImage, PayloadTooLarge, UnsupportedMediaType
from service.vision.apriltag import to_gray_u8

_PNG = b"\x89PNG\r\n\x1a\n"
_JPEG = b"\xff\xd8\xff"
#: JPEG start-of-frame markers (baseline, progressive, lossless...; not DHT/JPG/DAC).
_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


@dataclass(frozen=True, slots=True, kw_only=True)
class ImageHeader:
    media_type: str
    ext: str
    width: int
    height: int


def image_header(data: bytes, *, max_side_px: int) -> ImageHeader:
    """Kind and size of a PNG or JPEG: 415 for another kind, 422 for a broken header, 413 for
    a side over ``max_side_px`` (checked before decoding, so no decompression bomb is opened)."""
    if data.startswith(_PNG):
        if len(data) < 24 or data[12:16] != b"IHDR":
            raise InvalidImage("the PNG is truncated or has no IHDR chunk; send the whole file")
        w, h = struct.unpack(">II", data[16:24])
        head = ImageHeader(media_type="image/png", ext="png", width=w, height=h)
    elif data.startswith(_JPEG):
        head = _jpeg_header(data)
    else:
        raise UnsupportedMediaType(
            "the image part is neither PNG nor JPEG (by its first bytes); send PNG or JPEG, "
            "8- or 16-bit, gray or colour",
            details={"first_bytes": data[:8].hex()},
        )
    if head.width < 8 or head.height < 8:
        raise InvalidImage(
            f"the image is {head.width}x{head.height} px; a frame needs at least 8x8 px",
            details={"width": head.width, "height": head.height},
        )
    if max(head.width, head.height) > max_side_px:
        raise PayloadTooLarge(
            f"the image is {head.width}x{head.height} px; sides up to {max_side_px} px are "
            "accepted (ingest.max_image_side_px)",
            details={"width": head.width, "height": head.height, "max_side_px": max_side_px},
        )
    return head


def _jpeg_segments(data: bytes) -> Iterator[tuple[int, int, int]]:
    """``(offset, marker, length)`` of each marker segment that has a length, from the start.

    Fill bytes and the markers without a length (SOI, TEM, RSTn) are stepped over; a byte that
    is not 0xFF where a marker should be is yielded as marker ``-1`` (and ends the walk). The
    walk steps by the declared length without checking it: the caller judges it.
    """
    i, n = 2, len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            yield i, -1, 0
            return
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        (length,) = struct.unpack_from(">H", data, i + 2)
        yield i, marker, length
        i += 2 + length


def _jpeg_header(data: bytes) -> ImageHeader:
    n = len(data)
    for i, marker, _length in _jpeg_segments(data):
        if marker < 0:
            break
        if marker in _SOF:
            if i + 9 > n:
                break
            h, w = struct.unpack(">HH", data[i + 5 : i + 9])
            return ImageHeader(media_type="image/jpeg", ext="jpg", width=w, height=h)
    raise InvalidImage("the JPEG is truncated or has no frame header (SOF); send the whole file")


def check_integrity(data: bytes, head: ImageHeader) -> None:
    """422 unless the file is whole: every PNG chunk's CRC up to IEND, or a JPEG's end marker.

    About 0.3 ms for a 720p PNG, against ~10 ms for decoding it: the request path checks this
    and the detection worker decodes (a file that still fails to decode is marked ``failed``).
    """
    if head.media_type == "image/png":
        i, n = len(_PNG), len(data)
        view = memoryview(data)  # slices of it are not copies
        while True:
            if i + 12 > n:
                raise InvalidImage("the PNG is truncated (no IEND chunk); send the whole file")
            (length,) = struct.unpack_from(">I", data, i)
            end = i + 12 + length
            if end > n:
                raise InvalidImage("the PNG is truncated or corrupt (a chunk runs past the end)")
            (crc,) = struct.unpack_from(">I", data, end - 4)
            if zlib.crc32(view[i + 4 : end - 4]) != crc:
                raise InvalidImage(
                    "the PNG is corrupt (a chunk's CRC does not match); send the file unaltered"
                )
            if data[i + 4 : i + 8] == b"IEND":
                return
            i = end
    _check_jpeg_segments(data)
    if not data.rstrip(b"\x00").endswith(b"\xff\xd9"):
        raise InvalidImage("the JPEG is truncated (no end-of-image marker); send the whole file")


def _check_jpeg_segments(data: bytes) -> None:
    """422 unless the JPEG's marker segments chain whole from its start to a start of scan."""
    n = len(data)
    seen_sof = False
    for i, marker, length in _jpeg_segments(data):
        if marker < 0:
            raise InvalidImage(
                "the JPEG is corrupt (a marker segment is broken); send the file unaltered"
            )
        if length < 2 or i + 2 + length > n:
            break
        if marker in _SOF:
            seen_sof = True
        if marker == 0xDA:  # start of scan: entropy-coded data follows
            if not seen_sof:
                break
            return
    raise InvalidImage(
        "the JPEG is truncated or corrupt (no frame and scan headers); send the whole file"
    )


def screen_frame(data: bytes, *, width: int, height: int, max_side_px: int) -> ImageHeader:
    """What a frame must pass before anything else happens to it, from its bytes alone.

    Its kind and size from the header (415, 422, 413 as :func:`image_header`), its size
    against the camera's ``width`` x ``height`` (422 ``image_size_mismatch``: another stream
    mode, or a decompression bomb, refused before a pixel is decoded), then its structure
    (:func:`check_integrity`: a corrupt file is 422 whether or not it would be sampled out).
    """
    head = image_header(data, max_side_px=max_side_px)
    if (head.width, head.height) != (width, height):
        raise ImageSizeMismatch(
            f"the image is {head.width}x{head.height} px but the camera is configured (and "
            f"calibrated) at {width}x{height}; send frames in the camera's calibrated mode, "
            "or calibrate the new mode",
            details={
                "width": head.width,
                "height": head.height,
                "expected_width": width,
                "expected_height": height,
            },
        )
    check_integrity(data, head)
    return head


def decode_gray(data: bytes) -> NDArray[np.uint8]:
    """8-bit gray from PNG/JPEG bytes of any depth and channel count; 422 when it won't decode."""
    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        raise InvalidImage(
            "the image bytes do not decode (corrupt or truncated); send a valid PNG or JPEG"
        )
    return to_gray_u8(img)
