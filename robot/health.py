"""Per-input stream health, as openpilot's ``SubMaster`` keeps it: alive, rate and valid.

Pure: every query takes ``now`` (seconds on the loop's clock), so a recorded run replays
deterministically. Each message is stamped with its *own* receive time (when a STATUS reached
the host, when a frame arrived), never with the time the loop got round to looking at it, so a
loop that looks late cannot make a stale input look fresh. The loop STOPs when any input it
needs is not healthy.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass


@dataclass
class StreamHealth:
    """Health of one input stream.

    Parameters
    ----------
    name : str
        For messages ("camera", "ground", "link").
    timeout_s : float
        The stream is dead when its last valid message is older than this.
    expected_hz : float, optional
        When given, ``freq_ok`` checks that the recent rate is at least ``min_rate_ratio`` of it.
    """

    name: str
    timeout_s: float
    expected_hz: float | None = None
    min_rate_ratio: float = 0.5
    window: int = 10

    def __post_init__(self) -> None:
        self._stamps: deque[float] = deque(maxlen=self.window)
        self.last_time: float | None = None
        self.last_valid_time: float | None = None
        self.valid = False

    def update(self, now: float, valid: bool = True) -> None:
        """Record one message received at ``now``; ``valid`` is the message's own verdict.

        ``now`` is the message's receive time; an older stamp never moves the times back."""
        self.last_time = now if self.last_time is None else max(self.last_time, now)
        self.valid = bool(valid)
        if valid:
            if self.last_valid_time is None or now >= self.last_valid_time:
                self.last_valid_time = now
                self._stamps.append(now)

    def alive(self, now: float) -> bool:
        """A valid message arrived within ``timeout_s``."""
        return self.last_valid_time is not None and now - self.last_valid_time <= self.timeout_s

    def rate_hz(self, now: float) -> float:
        """Recent valid-message rate (0 when fewer than two messages)."""
        if len(self._stamps) < 2:
            return 0.0
        span = max(now, self._stamps[-1]) - self._stamps[0]
        return (len(self._stamps) - 1) / span if span > 0 else 0.0

    def freq_ok(self, now: float) -> bool:
        if self.expected_hz is None:
            return True
        if len(self._stamps) < 2:
            return self.alive(now)
        return self.rate_hz(now) >= self.min_rate_ratio * self.expected_hz

    def ok(self, now: float) -> bool:
        return self.alive(now) and self.valid and self.freq_ok(now)

    def why_not(self, now: float) -> str | None:
        """A short reason when not ok, else None."""
        if self.last_valid_time is None:
            return f"{self.name}: nothing valid yet"
        if not self.alive(now):
            return f"{self.name}: stale for {now - self.last_valid_time:.2f} s"
        if not self.valid:
            return f"{self.name}: last message invalid"
        if not self.freq_ok(now):
            return f"{self.name}: rate {self.rate_hz(now):.1f} Hz below expected {self.expected_hz:.1f} Hz"
        return None
