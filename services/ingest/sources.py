"""Operator sources: each yields, per arm and tick, a world-frame displacement r, tracking and control point.

- `script`: the modelled operator (`operator.py`) driving the hand through a list of targets.
- `file`: a recorded displacement file, JSON lines `{"t": s, "arm": "left", "r": [x, y, z]}` (optional
  "tracking", "control_point"), held sample-and-hold in sim time.
- `udp`: a UDP JSON stream of `DeviceSample` datagrams; a sample older than the tracking timeout (wall) is
  tracking loss. Malformed datagrams are rejected and counted.
- `zenoh`: `operator/<arm>/raw` samples (the panel's drag handle, other tools), same timeout rule.
"""

from __future__ import annotations

import bisect
import logging
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np

from locoman.schemas.keys import ARMS
from locoman.schemas.messages import DeviceSample

log = logging.getLogger("locoman")
ZERO3 = np.zeros(3)


@dataclass(frozen=True)
class Raw:
    r: np.ndarray  # (3,) [m] world
    tracking: bool
    control_point: str = "ee"


LOST = Raw(ZERO3, False)


class FileSource:
    """Sample-and-hold playback of a recorded displacement file by sim time."""

    def __init__(self, path: str, loop: bool) -> None:
        self.t: dict[str, list[float]] = {}
        self.s: dict[str, list[Raw]] = {}
        dec = msgspec.json.Decoder(_FileLine)
        for n, line in enumerate(Path(path).read_text().splitlines(), 1):
            if not line.strip():
                continue
            try:
                x = dec.decode(line)
            except msgspec.DecodeError as e:
                raise ValueError(f"{path}:{n}: {e}") from e
            ts = self.t.setdefault(x.arm, [])
            if ts and x.t < ts[-1]:
                raise ValueError(f"{path}:{n}: times for arm {x.arm} are not sorted ({x.t} s after {ts[-1]} s)")
            ts.append(x.t)
            self.s.setdefault(x.arm, []).append(Raw(np.asarray(x.r), x.tracking, x.control_point))
        self.loop = loop
        self.duration = max((ts[-1] for ts in self.t.values()), default=0.0)

    def get(self, arm: str, t: float) -> Raw:
        ts = self.t.get(arm)
        if not ts:
            return LOST
        if self.loop and self.duration > 0:
            t = t % (self.duration + 1e-3)
        i = bisect.bisect_right(ts, t) - 1
        return self.s[arm][i] if i >= 0 else LOST


class _FileLine(msgspec.Struct, forbid_unknown_fields=True):
    t: float
    arm: str
    r: list[float]
    tracking: bool = True
    control_point: str = "ee"

    def __post_init__(self) -> None:
        if len(self.r) != 3 or not all(np.isfinite(self.r)) or max(abs(v) for v in self.r) > 5.0:
            raise ValueError("r must be 3 finite values within +-5 m")
        if self.control_point not in ("ee", "base"):
            raise ValueError("control_point must be 'ee' or 'base'")
        if self.arm not in ARMS:
            raise ValueError(f"arm {self.arm!r} is not an arm of the robot; valid: {list(ARMS)}")


class LatestSource:
    """Newest device sample per arm with its wall receive time; older than `timeout_s` = tracking lost."""

    def __init__(self, timeout_s: float) -> None:
        self.timeout_ns = int(timeout_s * 1e9)
        self.latest: dict[str, tuple[int, Raw]] = {}
        self.lock = threading.Lock()

    def put(self, arm: str, raw: Raw) -> None:
        with self.lock:
            self.latest[arm] = (time.monotonic_ns(), raw)

    def get(self, arm: str, t: float) -> Raw:
        with self.lock:
            x = self.latest.get(arm)
        if x is None or time.monotonic_ns() - x[0] > self.timeout_ns:
            return LOST
        return x[1]


class UdpSource(LatestSource):
    def __init__(self, host: str, port: int, timeout_s: float, on_reject) -> None:
        super().__init__(timeout_s)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.on_reject = on_reject
        self.received = 0
        self._stop = threading.Event()
        self._dec = msgspec.json.Decoder(DeviceSample)
        self.thread = threading.Thread(target=self._run, name="udp", daemon=True)
        self.thread.start()
        log.info("UDP operator stream on %s:%d", host, self.port)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            try:
                s = self._dec.decode(data)
            except msgspec.DecodeError as e:
                self.on_reject(str(e))
                continue
            self.received += 1
            self.put(s.arm, Raw(np.asarray(s.r), s.tracking, s.control_point))

    def close(self) -> None:
        self._stop.set()
        self.sock.close()
