"""Helpers shared by CLI commands: failing with one clear line, atomic writes, the group class."""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path
from typing import Any, NoReturn

from typer.core import TyperGroup

EXIT_OK = 0
EXIT_QUALITY = 1
EXIT_BAD_INPUT = 2


class Group(TyperGroup):
    """Every ``calwatch`` command group (``typer.Typer(cls=Group)``): its help option defaults
    to False instead of None.

    Typer validates a parameter's value through pydantic unless it is a bool, so a parent
    group's help flag left at None made every ``calwatch <group> <command> --help`` import
    pydantic for nothing: about 0.08 s of the 0.5 s budget of CPU (``python -m bench cli``).
    """

    def get_help_option(self, ctx: Any) -> Any:
        opt = super().get_help_option(ctx)
        if opt is not None and opt.default is None:
            opt.default = False
        return opt


def fail(message: str, code: int = EXIT_BAD_INPUT) -> NoReturn:
    """Print one line to stderr and exit with ``code`` (2: bad input, 1: quality gate)."""
    print(f"calwatch: {message}", file=sys.stderr)
    raise SystemExit(code)


def _umask() -> int:
    """The process's umask, read without changing it where the kernel reports it."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)  # no /proc: read it by setting it, and put it back at once
    os.umask(mask)
    return mask


def write_atomic(path: Path, data: bytes | str) -> None:
    """Write ``data`` to ``path`` via a temporary file, fsync and rename: never half a file.

    The file gets the permissions a plain ``open(path, "w")`` would give it (0666 less the
    umask), not the 0600 of the temporary file it is written through.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    raw = data.encode() if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            f.write(raw)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
