"""write_atomic: whole files, and the permissions a plain open() would give them."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest

from service.cli._common import write_atomic


@pytest.fixture
def umask() -> Iterator[None]:
    old = os.umask(0o022)
    os.umask(old)
    yield
    os.umask(old)


@pytest.mark.parametrize("mask", [0o022, 0o002, 0o077])
def test_mode_follows_umask_like_open(tmp_path: Path, umask: None, mask: int) -> None:
    os.umask(mask)
    write_atomic(tmp_path / "out" / "a.json", '{"a": 1}')
    with open(tmp_path / "plain.json", "w") as f:
        f.write("{}")
    got = stat.S_IMODE((tmp_path / "out" / "a.json").stat().st_mode)
    assert got == stat.S_IMODE((tmp_path / "plain.json").stat().st_mode) == 0o666 & ~mask
    assert (tmp_path / "out" / "a.json").read_text() == '{"a": 1}'


def test_replaces_whole_file_and_leaves_no_temporary(tmp_path: Path) -> None:
    p = tmp_path / "b.bin"
    write_atomic(p, b"first")
    write_atomic(p, b"second")
    assert p.read_bytes() == b"second"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["b.bin"]
