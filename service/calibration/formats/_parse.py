"""Text to a mapping of keys, with the parser the text was written for.

- OpenCV FileStorage (XML, ``%YAML:1.0``, OpenCV 5's ``%YAML 1.2``, any YAML or JSON holding
  ``opencv-matrix`` nodes): read with ``cv2.FileStorage`` itself, matrices as float64 arrays.
- mrcal ``.cameramodel``: a Python dict literal (``ast.literal_eval``, as mrcal reads it).
- everything else: JSON or YAML (PyYAML's safe loader).
"""

from __future__ import annotations

import ast
import json
import re
from typing import Any

import cv2
import numpy as np
import yaml

from service.calibration.formats._common import InvalidCalibrationFile

_OPENCV_YAML_HEADER = re.compile(r"^%YAML[: ]1\.\d")
#: A ``# comment`` line or blank line, which both Python literals and YAML allow before the data.
_COMMENTS = re.compile(r"\A(?:[ \t]*(?:#[^\n]*)?\r?\n)*")


def _fs_node(node: cv2.FileNode) -> Any:
    """A FileStorage node as plain Python (matrices as float64 arrays)."""
    if node.isMap():
        keys = list(node.keys())
        if {"rows", "cols", "data"} <= set(keys) and "dt" in keys:
            return np.asarray(node.mat(), dtype=np.float64)
        return {k: _fs_node(node.getNode(k)) for k in keys}
    if node.isSeq():
        return [_fs_node(node.at(i)) for i in range(node.size())]
    if node.isInt():
        return int(node.real())
    if node.isReal():
        return float(node.real())
    if node.isString():
        return node.string()
    return None


def parse_filestorage(text: str) -> dict[str, Any]:
    """``text`` read by ``cv2.FileStorage`` (format detected by OpenCV from the content)."""
    try:
        fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    except (cv2.error, SystemError) as e:  # a malformed file: OpenCV's parser error
        lines = str(e.__cause__ or e).strip().splitlines()
        msg = lines[-1] if lines else "parse error"
        raise InvalidCalibrationFile(f"not a readable OpenCV FileStorage file: {msg}") from None
    try:
        if not fs.isOpened():
            raise InvalidCalibrationFile("not a readable OpenCV FileStorage file")
        try:
            out = _fs_node(fs.root())
        except (cv2.error, SystemError) as e:  # e.g. a matrix whose data do not fill it
            lines = str(e.__cause__ or e).strip().splitlines()
            raise InvalidCalibrationFile(
                f"an OpenCV FileStorage node cannot be read: {lines[-1] if lines else e}"
            ) from None
    finally:
        fs.release()
    if not isinstance(out, dict):
        raise InvalidCalibrationFile("an OpenCV calibration file must be a mapping of keys")
    return out


def is_filestorage(text: str) -> bool:
    """Whether ``text`` was written for OpenCV's own parser (so PyYAML would refuse it)."""
    head = text.lstrip("\ufeff \t\r\n")
    return (
        head.startswith("<")
        or bool(_OPENCV_YAML_HEADER.match(head))
        or "opencv-matrix" in text
        or "opencv_storage" in text
    )


def _python_literal(text: str) -> Any:
    """An mrcal ``.cameramodel``: comment lines, then a dict literal."""
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        return None


def parse(text: str) -> tuple[str, dict[str, Any]]:
    """``(parser, mapping)``; ``parser`` is ``filestorage``, ``python``, ``json`` or ``yaml``."""
    if not text.strip():
        raise InvalidCalibrationFile("the calibration file is empty")
    if is_filestorage(text):
        return "filestorage", parse_filestorage(text)
    body = text[_COMMENTS.match(text).end() :]  # type: ignore[union-attr]
    if body.startswith("{"):
        try:
            out = json.loads(text)
            kind = "json"
        except ValueError:
            out = _python_literal(text)
            kind = "python"
        if isinstance(out, dict):
            return kind, out
    try:
        out = yaml.safe_load(text)
    except RecursionError:
        raise InvalidCalibrationFile("the file nests too deeply to be a calibration") from None
    except yaml.YAMLError as e:
        lines = str(e).strip().splitlines()
        raise InvalidCalibrationFile(
            f"not valid YAML, JSON, OpenCV FileStorage or mrcal: {lines[0] if lines else e}"
        ) from None
    if not isinstance(out, dict):
        raise InvalidCalibrationFile(
            "a calibration file must be a mapping of keys (YAML, JSON, OpenCV FileStorage or an "
            "mrcal .cameramodel)"
        )
    return "yaml", out
