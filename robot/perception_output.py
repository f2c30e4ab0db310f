"""What the perception pipeline hands the decision loop for one frame
(:class:`PerceptionOutput`, made by :meth:`robot.pipeline.PerceptionPipeline.process` and
completed by its ``remember`` with what the hazard memory knows)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from perception.fusion import FusionResult
from perception.terrain import TerrainResult

from .hazard_memory import Sighting


@dataclass
class PerceptionOutput:
    """What the loop decides on for one frame."""

    disparity: np.ndarray
    terrain: TerrainResult
    traversable: bool
    decision: float
    label: str
    fusion: FusionResult | None
    disparity_source: str
    image: np.ndarray | None = None  # the reference image the maps refer to (colour or grey)
    timings_ms: dict[str, float] = field(default_factory=dict)
    classifier_traversable: bool = False
    corridor_clear_m: float = float("nan")  # nearest obstacle in the corridor, along the ground (m)
    vetoes: tuple[str, ...] = ()  # names from VETOES that overruled (or would overrule) a go
    negative_clear_m: float = float("nan")  # nearest missing ground in the corridor (m)
    #: where that missing ground ends, floor seen again (m; inf: no far side seen, a drop;
    #: nan: none nearer than 2 m): :attr:`VetoResult.negative_far_m`
    negative_far_m: float = float("nan")
    vetoes_checked: tuple[str, ...] = ()
    slope_go: bool = False  # the geometry's go stood in for the classifier's stop (a slope)
    #: this frame's missing ground and seen floor, for the memory (:meth:`PerceptionPipeline.remember`)
    sighting: Sighting | None = None
    #: nearest remembered missing ground in the corridor (m, like negative_clear_m; nan: not asked)
    remembered_m: float = float("nan")
    slope_go_held: bool = False  # a slope go refused: a drop remembered within the latch's reach
    #: the classifier's go with its rule's blind zone falling (``VetoParams.rule_seen_fall_m``),
    #: not yet taken: :meth:`robot.pipeline.PerceptionPipeline.remember` takes it where the
    #: memory saw the blind zone as floor, and says so in ``floor_seen_go``
    fall_go: bool = False
    floor_seen_go: bool = False

    @property
    def ground_found(self) -> bool:
        return bool(self.terrain.ground)

    @property
    def why_not(self) -> str:
        """What said stop (``classifier``, veto names) and what stood in for the classifier's
        stop (``slope-go``: see :attr:`slope_go`; ``floor-seen-go``: :attr:`floor_seen_go`)."""
        return " ".join((["classifier"] if not self.classifier_traversable else [])
                        + list(self.vetoes) + (["slope-go"] if self.slope_go else [])
                        + (["slope-go-held"] if self.slope_go_held else [])
                        + (["floor-seen-go"] if self.floor_seen_go else []))
