"""What the hardening tests and ``bench/bench_hardening.py`` send: a PNG bomb, a timed
anonymous upload over a raw socket, and a server's resident memory."""

from __future__ import annotations

import functools
import select
import socket
import struct
import time
import zlib
from dataclasses import dataclass


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


@functools.cache
def png_bomb(side_px: int = 8192) -> bytes:
    """A valid all-zero 16-bit RGB PNG of ``side_px`` squared: ~390 KB that decode to
    ``6 * side_px**2`` bytes (402 MB at 8192)."""
    row = bytes(1 + 6 * side_px)  # filter byte 0, then 3 channels x 2 bytes per pixel
    z = zlib.compressobj(9)
    rows_per_block = 256
    block = row * rows_per_block
    parts = [z.compress(block) for _ in range(side_px // rows_per_block)]
    parts.append(z.compress(row * (side_px % rows_per_block)))
    parts.append(z.flush())
    ihdr = struct.pack(">IIBBBBB", side_px, side_px, 16, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + _chunk(b"IHDR", ihdr)
        + _chunk(b"IDAT", b"".join(parts))
        + _chunk(b"IEND", b"")
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class TimedPost:
    status: int
    seconds: float  # from the end of the request head to the first byte of the answer
    body_bytes_sent: int
    answer: bytes


def timed_post(
    host: str,
    port: int,
    path: str,
    *,
    declared_bytes: int,
    headers: dict[str, str] | None = None,
    timeout_s: float = 30.0,
) -> TimedPost:
    """POST ``declared_bytes`` of zeros as a body, stopping as soon as the server answers."""
    head = [f"POST {path} HTTP/1.1", f"Host: {host}:{port}", f"Content-Length: {declared_bytes}"]
    head += [f"{k}: {v}" for k, v in (headers or {"Content-Type": "application/json"}).items()]
    sock = socket.create_connection((host, port), timeout=timeout_s)
    try:
        sock.sendall(("\r\n".join(head) + "\r\n\r\n").encode("ascii"))
        sock.setblocking(False)
        zeros = bytes(1 << 20)
        sent = 0
        got = b""
        t0 = time.perf_counter()
        deadline = t0 + timeout_s
        while time.perf_counter() < deadline:
            want_write = [sock] if sent < declared_bytes else []
            readable, writable, _ = select.select([sock], want_write, [], 1.0)
            if readable:
                data = sock.recv(65536)
                if not data:
                    break
                got += data
                if b"\r\n\r\n" in got:
                    break
            if writable:
                try:
                    sent += sock.send(zeros[: min(len(zeros), declared_bytes - sent)])
                except (BlockingIOError, InterruptedError):
                    pass
                except (BrokenPipeError, ConnectionResetError):
                    want_write = []
        seconds = time.perf_counter() - t0
        # the rest of a short answer (its JSON body), for the test's messages
        sock.setblocking(True)
        sock.settimeout(1.0)
        try:
            while len(got) < 65536:
                data = sock.recv(65536)
                if not data:
                    break
                got += data
                if got.split(b"\r\n\r\n", 1)[-1].rstrip().endswith(b"}"):
                    break
        except (TimeoutError, OSError):
            pass
    finally:
        sock.close()
    status = int(got.split(b" ", 2)[1]) if got.startswith(b"HTTP/") else 0
    return TimedPost(status=status, seconds=seconds, body_bytes_sent=sent, answer=got)


def rss_bytes(pid: int) -> int:
    import psutil

    return int(psutil.Process(pid).memory_info().rss)


@dataclass(frozen=True, slots=True, kw_only=True)
class Measured:
    statuses: list[int]
    seconds: list[float]  # per request, to the answer
    rss_before_bytes: int
    rss_peak_bytes: int  # the highest of the samples after each request

    @property
    def growth_mib(self) -> float:
        return (self.rss_peak_bytes - self.rss_before_bytes) / 2**20


def anonymous_posts(
    host: str, port: int, pid: int, path: str, *, n: int = 4, size: int = 150 * 2**20
) -> Measured:
    """``n`` anonymous POSTs of ``size`` bytes each (issue 14's first finding)."""
    before = rss_bytes(pid)
    statuses, seconds, peak = [], [], before
    for _ in range(n):
        got = timed_post(host, port, path, declared_bytes=size)
        statuses.append(got.status)
        seconds.append(got.seconds)
        peak = max(peak, rss_bytes(pid))
    time.sleep(0.2)  # the server has discarded what it read by now
    peak = max(peak, rss_bytes(pid))
    return Measured(
        statuses=statuses, seconds=seconds, rss_before_bytes=before, rss_peak_bytes=peak
    )


def bomb_posts(
    url: str, pid: int, rig: str, camera: str, token: str, *, n: int = 8, t0: float
) -> tuple[Measured, list[str]]:
    """``n`` 8192x8192 16-bit PNG bombs as frames of ``camera``: the answers and codes."""
    import json

    import httpx

    before = rss_bytes(pid)
    statuses, seconds, codes, peak = [], [], [], before
    with httpx.Client(base_url=url, timeout=60.0, trust_env=False) as c:
        for k in range(n):
            meta = json.dumps({"camera_id": camera, "timestamp": t0 + k}).encode()
            files = {
                "meta": (None, meta, "application/json"),
                "image": ("bomb.png", png_bomb(), "image/png"),
            }
            start = time.perf_counter()
            r = c.post(
                f"/v1/rigs/{rig}/frames", files=files, headers={"Authorization": f"Bearer {token}"}
            )
            seconds.append(time.perf_counter() - start)
            statuses.append(r.status_code)
            codes.append(str(r.json().get("error", {}).get("code", r.json().get("status"))))
            peak = max(peak, rss_bytes(pid))
    time.sleep(0.5)  # a frame that was taken would be decoding by now
    peak = max(peak, rss_bytes(pid))
    return (
        Measured(statuses=statuses, seconds=seconds, rss_before_bytes=before, rss_peak_bytes=peak),
        codes,
    )
