"""The stop/go decider's parameters (:class:`DecisionParams`, used by :mod:`robot.decision` and
:mod:`robot.detour_plan`), each with the measurement that set it.

Distances are metres, angles radians, times seconds on the loop's clock; "the leg" is the
pattern leg the base was driving when a detour began, and offsets are measured from its line.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class DecisionParams:
    resume_frames: int = 3
    blocked_timeout_s: float = 1.5
    turn_rate_radps: float = 0.6
    heading_tolerance_rad: float = 0.12
    bypass_distance_m: float = 0.8
    pass_distance_m: float = 0.9       # then parallel to the leg, past the obstacle
    min_turn_rad: float = 0.8          # turn at least this far: clears the robot's half-width
    bypass_speed_mps: float = 0.15
    max_turn_s: float = 6.0
    # An unplanned detour turn that faced its target and is not clear looks this long, then
    # turns on (it looked until ``max_turn_s``: 6 s a 0.8 rad step; on seeds 21/22 a view that
    # cleared while looking did so within 0.5 s of facing, in all 6 of 52 looks).
    look_s: float = 2.0
    # Where the pass ends, from the obstacle distance measured when the detour began: the
    # camera's offset ahead of the odometry point, the depth a face hides (assumed: only the
    # face is seen), the body behind the odometry point and a clearance. Then the host turns
    # square toward the leg and looks; still blocked, it passes on by ``pass_step_m``.
    camera_ahead_m: float = 0.2
    assumed_depth_m: float = 0.5
    body_rear_m: float = 0.2
    pass_clearance_m: float = 0.1
    pass_step_m: float = 0.25
    rejoin_tolerance_m: float = 0.03
    # The planned detour around a measured hole (see the module docstring). The measure
    # places the far edge and the sides short of the real ones by up to ~0.15 m (the top of a
    # hole's walls reads as floor within the tolerance): ``extent_margin_m`` makes up for it.
    sweep_radius_m: float = 0.26       # half the body's diagonal: what a turn in place sweeps
    # What a turn in place sweeps of the ground contacts (the wheels on the axle, 0.13 m out,
    # reach 0.17 m; the casters 0.175 m fore and aft): the body's corners may overhang a hole,
    # a wheel or caster may not (0.26 here cost 2.7 % strict on seeds 21/22 with ideal eyes).
    hole_sweep_m: float = 0.2
    sweep_clearance_m: float = 0.06
    extent_margin_m: float = 0.15      # on the far edge (measured 0.11-0.16 m short)
    side_margin_m: float = 0.1         # on the sides (measured 0.05-0.08 m short)
    body_front_m: float = 0.2          # the body ahead of the odometry point
    max_offset_m: float = 1.1          # farthest from the leg's line a planned detour goes
    leg_end_margin_m: float = 0.02     # a pass ends this much before the leg's end at most
    out_step_m: float = 0.25           # still in the way beside it: out this much further
    out_stop_m: float = 0.6            # ... unless something stands in the corridor this near
    open_extra_m: float = 0.2          # a side cut off by the view: assumed this much wider
    side_tie_m: float = 0.15           # sides this close in reach: go round the outside
    planned_wait_s: float = 3.0        # a detour step not clear: hold this long, then act
    # Blocked with nothing measured (no obstacle within ``out_stop_m``, no hole's extent): a
    # classifier STOP on rough ground, mostly 0.7-1.5 s long on seed 22's gravel; a detour
    # waits this long for it to clear (each one started there chained on into a wander).
    unmeasured_wait_s: float = 3.0
    align_rad: float = 0.35            # heading this close to the leg's: its line is the frame
    # Boxed in at the widest offset (the leg's heading and the way back both blocked): hold
    # still, look the other way at most every ``boxed_look_s``; still boxed after
    # ``boxed_give_up_s``, STOP the mission (seed 23 turned +-90 degrees every 5.5 s for 98 s).
    # The clock runs until the robot gets ``boxed_progress_m`` further along the leg than where
    # it started (or rejoins it), whatever it does meanwhile (a clear frame now and then passed
    # on a few cm and restarted it each time: seed 23 went back and forth 240 s, never gave up).
    # A rejoin at the same place keeps the clock and the side boxed in (robot/boxed_in.py).
    boxed_look_s: float = 15.0
    boxed_give_up_s: float = 45.0
    boxed_progress_m: float = 0.25
