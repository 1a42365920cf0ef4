"""A stream's publisher, declared in one place for the services' shell, `locoman replay` and `locoman resim`:
BLOCK congestion unless asked otherwise (the services' publishers in real time use DROP:
`GraphConfig.blocks`), REAL_TIME priority, express (no batching delay), JSON; and, for the streams in
`VIEWED`, its view mirror (`@view/<stream>`, schemas/keys.py)."""

from __future__ import annotations

import time

import zenoh

from locoman.schemas.keys import Keys, viewed


class Throttle:
    """At most one event per period (rate_hz [Hz]) of a clock in ns, on a fixed schedule: `due(now_ns)` is
    true for the first call at or after each slot, so a 1 kHz stream through a 60 Hz throttle gives 60 Hz
    on average (not 1 kHz / ceil(1000/60) = 58.8). After a gap longer than a period the schedule starts over
    at the next call, so a stream that resumes is not let through in a burst."""

    def __init__(self, rate_hz: float) -> None:
        if not rate_hz > 0:
            raise ValueError(f"throttle rate must be > 0 Hz, got {rate_hz!r}")
        self.period_ns = int(round(1e9 / rate_hz))
        self._next: int | None = None

    def due(self, now_ns: int) -> bool:
        nx = self._next
        if nx is not None and now_ns < nx:
            return False
        late = nx is None or now_ns - nx >= self.period_ns
        self._next = (now_ns if late else nx) + self.period_ns
        return True


class StreamPublisher:
    """`put(payload)` publishes on `locoman/<robot>/<stream>` and, for a viewed stream, on its view mirror at
    most view_rate_hz (the newest message of each period, wall clock; DROP congestion, so a display that can
    not keep up loses view messages and never holds up the caller). `mirrored` counts the view messages."""

    def __init__(self, session: zenoh.Session, keys: Keys, stream: str, *, view_rate_hz: float,
                 express: bool = True, block: bool = True,
                 priority: zenoh.Priority = zenoh.Priority.REAL_TIME) -> None:
        self.stream = stream
        self.key = f"{keys.prefix}/{stream}"
        self.pub = session.declare_publisher(
            self.key, encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP,
            priority=priority, express=express)
        self.view: zenoh.Publisher | None = None
        self._throttle: Throttle | None = None
        self.mirrored = 0
        if viewed(stream):
            self.view = session.declare_publisher(keys.view(self.key), encoding=zenoh.Encoding.APPLICATION_JSON,
                                                  congestion_control=zenoh.CongestionControl.DROP,
                                                  priority=zenoh.Priority.DATA, express=True)
            self._throttle = Throttle(view_rate_hz)

    @property
    def matching_status(self):
        return self.pub.matching_status

    def put(self, payload: bytes, now_ns: int | None = None) -> None:
        """Publish `payload`; `now_ns` (CLOCK_MONOTONIC [ns], read here if None) paces the view mirror."""
        self.pub.put(payload)
        if self._throttle is not None and self._throttle.due(time.monotonic_ns() if now_ns is None else now_ns):
            self.view.put(payload)
            self.mirrored += 1

    def undeclare(self) -> None:
        self.pub.undeclare()
        if self.view is not None:
            self.view.undeclare()
