"""What the on-board loop keeps of each step and each FAILSAFE: the records the run report, the
live view and the replay tests read (:class:`StepRecord`, :class:`FailsafeEvent`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class FailsafeEvent:
    """The base latched FAILSAFE (or rebooted): when, why, and what the host did about it."""

    t: float
    cause: str
    action: str
    rearmed_t: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"t": self.t, "cause": self.cause, "action": self.action, "rearmed_t": self.rearmed_t}


@dataclass
class StepRecord:
    """One loop iteration, as the report and the replay tests see it."""

    t: float
    seq: int | None
    healthy: bool
    traversable: bool | None
    ground: bool | None
    decision: float | None
    command: str
    v: float
    w: float
    mode: str
    reason: str
    odom: tuple[float, float, float] | None
    timings_ms: dict[str, float] = field(default_factory=dict)
    wall: float | None = None  # wall-clock seconds (monotonic); ``t`` is the loop's clock
    why_not: str = ""  # what said stop on this step's frame (PerceptionOutput.why_not)

    def key(self) -> tuple:
        """The fields that must repeat exactly in a replay (no wall-clock values)."""
        return (self.seq, self.healthy, self.traversable, self.ground, self.command,
                round(self.v, 3), round(self.w, 3), self.mode)
