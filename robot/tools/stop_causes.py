"""Which part stopped each frame of a recorded run, and what the world's truth says lies there.

``python -m robot.tools.stop_causes RUN.mcap REPORT_DIR [--from T] [--world terrain --seed 23]``
replays the recording's frames (bit-exact, :class:`perception.camera.mcap_io.McapReplay`) through
a fresh :class:`robot.pipeline.PerceptionPipeline` built as ``robot.run`` builds it, with its
hazard memory fed the odometry the run logged for each frame (``decisions.csv``: its ``seq``,
``odom_*`` and ``t`` columns), and for every frame the run did not find traversable from ``--from``
on says which parts said stop:

- ``svm``: the classifier's own decision at or below the model's threshold (the value is given),
- ``rule``: the model's missing-floor rule fired (:class:`models.rule.MissingFloorRule`: its
  column below its minimum; the decision is then capped at the rule's cap),
- the frame's vetoes (``obstacle-in-corridor``, ``negative-obstacle``, ...),
- ``remembered``: the memory holds missing ground in the corridor within the stop distance (when
  the pipeline has not named it already as its ``remembered-negative`` veto),
- ``slope-go-held``: a slope go the memory refused.

Each record also says what the robot knew of the ground it would drive onto: ``vouched``, the
share of the corridor's cells from the camera's point to the stop distance plus a cell (the
floor-seen go's stretch) that the memory's floor-seen record held
(:meth:`robot.hazard_memory.HazardMemory.floor_seen`: seen as floor from beyond the blind
zone), and ``turned_deg``, how far the logged heading had turned since the robot was last
``TURN_FROM_M`` away from where it stands (after a turn in place only the approach can have
seen the corridor's first half metre). The printout counts the stops that only the classifier
made (``svm``, ``rule``) by those two. Stops also make turns (the detour turns after one), so
a stop after a turn was not necessarily made by it: seed 23's ridge crest stops the classifier
head-on too.

With ``--world``/``--seed`` (a simulated run) each frame also gets the world's truth at the
logged odometry pose (the odometry is off the true pose by what ``summary.json``'s
``odometry_error_max_m`` says): the nearest obstacle or hole in a corridor the memory's width
(0.5 m) wide, and whether it lies within 0.5 m (the label's distance: a stop there is right) or
1 m. The replay's own verdict is compared with the logged one (``traversable`` column): the
memory is fed the logged (rounded) odometry, not the STATUS itself, so a few frames may differ;
the agreement is printed. A tool, beside the loop: nothing on the robot imports it.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections import Counter
from pathlib import Path
from typing import Any

__all__ = ["stop_parts", "truth_bucket", "tabulate", "turned_since", "classifier_stops", "main"]

#: ``turned_deg`` is measured from the last logged pose at least this far (m) from where the
#: robot stands
TURN_FROM_M = 0.3
#: a stop at least this far (deg) into a turn since then counts as one after a turn in place
TURN_IN_PLACE_DEG = 45.0


class _Capture:
    """The classifier with its last input kept (the rule's column is read from it)."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.features = None

    def predict(self, features):
        self.features = features
        return self.inner.predict(features)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


def stop_parts(out: Any, threshold: float, rule: dict[str, Any] | None, features: Any,
               stop_distance_m: float) -> list[str]:
    """The parts that said stop on ``out`` (a :class:`robot.pipeline.PerceptionOutput` after
    ``remember``); empty when it is traversable."""
    if out.traversable:
        return []
    parts: list[str] = []
    fired = False
    if rule and features is not None:
        col = int(rule["feature_index"])
        fired = bool(float(features.reshape(-1)[col]) < float(rule["min_value"]))
    if fired:
        parts.append("rule")
    # Capped by the rule, the SVM's own value is known only when it is below the cap.
    if not out.classifier_traversable and (not fired or out.decision < float(rule["cap"])):
        parts.append("svm")
    parts.extend(out.vetoes)
    if out.remembered_m < stop_distance_m and "remembered-negative" not in parts:
        parts.append("remembered")   # the memory's veto is named by the pipeline once it holds
    if out.slope_go_held:
        parts.append("slope-go-held")
    return parts


def truth_bucket(distance: float | None) -> str:
    """``<0.5`` (a hazard within the label's distance), ``<1`` or ``clear`` (none within 1 m)."""
    if distance is None or not math.isfinite(distance):
        return "clear"
    return "<0.5" if distance < 0.5 else ("<1" if distance < 1.0 else "clear")


def tabulate(records: list[dict[str, Any]]) -> Counter:
    """Counts of (parts, truth bucket) over the stopped records."""
    return Counter((" ".join(r["parts"]) or "-", r.get("truth", "?")) for r in records
                   if not r["traversable"])


def turned_since(history: list[tuple[float, float, float]], far_m: float = TURN_FROM_M) -> float:
    """How far (deg, unsigned) the heading of ``history``'s last pose ``(x, y, heading)`` has
    turned from that of the latest earlier pose at least ``far_m`` from it (from the first
    pose when none is that far: the robot has not moved off its start)."""
    if not history:
        return 0.0
    x, y, h = history[-1]
    then = history[0][2]
    for px, py, ph in reversed(history[:-1]):
        if math.hypot(px - x, py - y) >= far_m:
            then = ph
            break
    return abs(math.degrees((h - then + math.pi) % (2 * math.pi) - math.pi))


def classifier_stops(records: list[dict[str, Any]], turn_deg: float = TURN_IN_PLACE_DEG) -> Counter:
    """Counts of the stops only the classifier made (parts within ``svm``, ``rule``) by
    ``(after a turn in place?, vouched)``: ``vouched`` ``none`` (0), ``part`` or ``all`` (1.0)."""
    out: Counter = Counter()
    for r in records:
        if r["traversable"] or not r["parts"] or not set(r["parts"]) <= {"svm", "rule"}:
            continue
        v = float(r["vouched"])
        share = "none" if v <= 0 else ("all" if v >= 1 else "part")
        out[(float(r["turned_deg"]) >= turn_deg, share)] += 1
    return out


def _pipeline(path: Path):
    """The replay source and a pipeline built as ``robot.run`` builds it (the recorded model)."""
    from models.runtime import TraversabilityClassifier
    from perception.camera.mcap_io import McapReplay
    from perception.terrain import DEFAULT_SPEC

    from ..config import shipped_model_path
    from ..pipeline import PerceptionPipeline, veto_params_for

    cam = McapReplay(path)
    clf = TraversabilityClassifier.load(shipped_model_path(), expected_spec=DEFAULT_SPEC)
    info = cam.camera_info
    mount = {}
    if "mount" not in (info.extra or {}) and str((info.extra or {}).get("recorded_from", "")).startswith("sim://"):
        # A sim recording made before recordings kept the camera's mounting: the default rig's.
        from ..sim.rig import RigConfig
        rig = RigConfig()
        mount = dict(mount_height_m=rig.mount_height, mount_pitch_deg=rig.pitch_deg)
    pipe = PerceptionPipeline(info.calibration, _Capture(clf), DEFAULT_SPEC,
                              fuse=False, vetoes=veto_params_for(info, **mount))
    return cam, pipe, clf


def _world(name: str | None, seed: int, config: dict[str, Any]):
    if not name:
        return None
    from ..config import RobotConfig
    from ..mission import pattern_from_config
    from ..sim.body import BodyConfig
    from ..sim.rig import RigConfig
    from ..sim.world import SimWorld
    from ..simulation import world_scene_for

    keys = {k: config[k] for k in ("spacing", "legs", "speed") if k in config}
    scene = world_scene_for(name, seed, pattern_from_config(RobotConfig(**keys)))
    return SimWorld(scene, RigConfig().with_(mount_x=BodyConfig().length / 2), rng=seed)


def replay(path: Path, report: Path, start_t: float = 0.0, world: str | None = None,
           seed: int = 1) -> list[dict[str, Any]]:
    """One record per logged frame from ``start_t`` on: read it, process it, feed the memory the
    logged odometry, name the parts that stopped it and (``world``) ask the world."""
    from perception.camera import EndOfStream
    from perception.errors import FrameError

    from ..sim.body import Pose2D

    rows = {int(r["seq"]): r for r in csv.DictReader(open(report / "decisions.csv")) if r["seq"]}
    summary = json.loads((report / "summary.json").read_text()) if (report / "summary.json").exists() else {}
    cam, pipe, clf = _pipeline(path)
    meta = clf.info.metadata
    rule = meta.get("rule") if isinstance(meta.get("rule"), dict) else None
    threshold = clf.info.decision_threshold
    sim = _world(world, seed, summary.get("config") or {})
    stop_m = pipe.veto_params.stop_distance_m
    cell = pipe.memory.params.cell_m
    records: list[dict[str, Any]] = []
    history: list[tuple[float, float, float]] = []
    try:
        while True:
            try:
                frame = cam.read(timeout=5.0)
            except (EndOfStream, FrameError):   # the end, or damage (what came before counts)
                break
            row = rows.get(int(frame.seq))
            out = pipe.process(frame, fuse=False)
            if row is None:
                continue
            t = float(row["t"])
            odom = (float(row["odom_x"]), float(row["odom_y"]), float(row["odom_heading"]))
            pipe.remember(out, odom, t)
            history.append(odom)
            if t < start_t:
                continue
            rec: dict[str, Any] = {
                "t": t, "seq": int(frame.seq), "odom": odom, "traversable": bool(out.traversable),
                "logged_traversable": row["traversable"] == "1", "logged_why": row["why_not"],
                "decision": round(float(out.decision), 3),
                "parts": stop_parts(out, threshold, rule, pipe.classifier.features, stop_m),
                "obstacle_m": float(out.corridor_clear_m), "negative_m": float(out.negative_clear_m),
                "remembered_m": float(out.remembered_m),
                "vouched": round(pipe.memory.floor_share(odom, 0.0, stop_m + cell), 3),
                "turned_deg": round(turned_since(history), 1)}
            if sim is not None:
                hit = sim.corridor(0.5, pose=Pose2D(*odom))
                rec.update(truth_m=hit.distance, truth_kind=hit.kind, truth=truth_bucket(hit.distance))
            records.append(rec)
    finally:
        cam.close()
        if sim is not None:
            sim.close()
    return records


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m robot.tools.stop_causes", description=__doc__.split("\n")[0])
    ap.add_argument("recording", type=Path)
    ap.add_argument("report", type=Path, help="the run's report folder (decisions.csv)")
    ap.add_argument("--from", dest="start", type=float, default=0.0, help="from this loop time (s)")
    ap.add_argument("--world", default=None, help="the simulated world's name, for the truth")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None, help="write every record here")
    a = ap.parse_args(argv)
    recs = replay(a.recording, a.report, a.start, a.world, a.seed)
    agree = sum(r["traversable"] == r["logged_traversable"] for r in recs)
    print(f"{len(recs)} frames from t={a.start:g} s; the replay agrees with the run on {agree}")
    for (parts, truth), n in sorted(tabulate(recs).items(), key=lambda kv: -kv[1]):
        print(f"{n:5d}  stopped by {parts:40s} truth {truth}")
    split = classifier_stops(recs)
    if split:
        for turned in (True, False):
            by = {v: split[(turned, v)] for v in ("none", "part", "all")}
            if sum(by.values()):
                what = (f"after turning {TURN_IN_PLACE_DEG:g} deg or more in place" if turned
                        else "otherwise")
                print(f"{sum(by.values()):5d}  stopped by the classifier alone {what}; the "
                      f"corridor vouched for as floor: none {by['none']}, part {by['part']}, "
                      f"all {by['all']}")
    if a.json:
        a.json.write_text(json.dumps(recs, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
