"""The run report: summary (JSON and Markdown), driven path over the world map, sample overlay
frames and a per-stage latency table, written to one folder."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np


def latency_table(stages_ms: dict[str, list[float]]) -> list[dict[str, float | str]]:
    """Median, p90 and max per stage (ms), sorted by median."""
    rows = []
    for name, vals in stages_ms.items():
        a = np.asarray(vals, dtype=np.float64)
        if a.size:
            rows.append({"stage": name, "median_ms": float(np.median(a)),
                         "p90_ms": float(np.percentile(a, 90)), "max_ms": float(a.max()),
                         "n": int(a.size)})
    return sorted(rows, key=lambda r: -r["median_ms"])


def plot_path(path_png: Path, pattern: np.ndarray, odom_path: np.ndarray,
              true_path: np.ndarray | None = None, obstacles: list[dict[str, Any]] | None = None,
              stops: np.ndarray | None = None, collisions: np.ndarray | None = None,
              title: str = "", falls: np.ndarray | None = None) -> Path:
    """Top-down map: pattern, driven path (odometry and, in simulation, ground truth),
    obstacles, holes/drops/stairs (black hatched), rough patches (tan), hills (dotted circles:
    brown up, cyan down), stop points, collisions and falls."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    fig, ax = plt.subplots(figsize=(7, 7), dpi=110)
    for o in obstacles or []:
        x, y = o["x"], o["y"]
        shape = o.get("shape")
        if shape in ("hole", "patch"):
            sx, sy = o["size"][:2]
            hole = shape == "hole"
            ax.add_patch(Rectangle((x - sx / 2, y - sy / 2), sx, sy, facecolor="black" if hole
                                   else "tan", alpha=0.35 if hole else 0.3, hatch="xx" if hole else "..",
                                   edgecolor="black" if hole else "peru", lw=0.8))
            if hole:
                ax.annotate(f"{o.get('role', 'hole')} {o.get('depth', 0):.2f} m", (x, y),
                            fontsize=6, ha="center", va="center")
            continue
        if shape == "hill":
            ax.add_patch(Circle((x, y), o["radius"], fill=False, ls=":", lw=1,
                                color="tab:brown" if o.get("height", 0) > 0 else "tab:cyan"))
            continue
        if o.get("shape") == "cylinder":
            ax.add_patch(Circle((x, y), o.get("radius", 0.2), color="tab:red", alpha=0.5))
        else:
            sx, sy = o.get("size", (0.3, 0.3))[:2]
            ax.add_patch(Rectangle((x - sx / 2, y - sy / 2), sx, sy, angle=0.0,
                                   color="tab:red", alpha=0.5))
    if len(pattern):
        ax.plot(pattern[:, 0], pattern[:, 1], "--", color="grey", lw=1.5, label="search pattern")
    if true_path is not None and len(true_path):
        ax.plot(true_path[:, 0], true_path[:, 1], "-", color="tab:blue", lw=2, label="driven (truth)")
    if len(odom_path):
        ax.plot(odom_path[:, 0], odom_path[:, 1], ":", color="tab:green", lw=1.5, label="odometry")
    if stops is not None and len(stops):
        ax.plot(stops[:, 0], stops[:, 1], "o", ms=5, color="tab:orange", label="stops")
    if collisions is not None and len(collisions):
        ax.plot(collisions[:, 0], collisions[:, 1], "x", ms=9, color="black", label="collision")
    if falls is not None and len(falls):
        ax.plot(falls[:, 0], falls[:, 1], "v", ms=9, color="tab:purple", label="fall")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper right", fontsize=8)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path_png)
    plt.close(fig)
    return path_png


def write_report(out: Path, summary: dict[str, Any], stages_ms: dict[str, list[float]],
                 frames: list[tuple[str, np.ndarray]]) -> dict[str, Any]:
    """Write summary.json, summary.md and the overlay frames; returns the JSON object."""
    out.mkdir(parents=True, exist_ok=True)
    table = latency_table(stages_ms)
    summary = dict(summary, latency=table)
    (out / "frames").mkdir(exist_ok=True)
    names = []
    for name, img in frames:
        p = out / "frames" / f"{name}.png"
        cv2.imwrite(str(p), img)
        names.append(p.name)
    summary["frames"] = names
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=_jsonable))
    lines = ["# stereotrav run", ""]
    for key in ("result", "mission", "camera", "link", "clock", "duration_s", "wall_s",
                "frames_processed", "fps", "wall_fps", "coverage", "coverage_strict",
                "coverage_strict_beyond_detours", "pattern_length_m", "driven_length_m", "stops",
                "detours", "collisions", "falls", "odometry_error_max_m", "odometry_error_max_deg",
                "world", "base", "link_errors", "perception_errors", "final_state"):
        if key in summary:
            lines.append(f"- **{key}**: {_fmt(summary[key])}")
    events = summary.get("failsafe_events") or []
    lines += ["", "## FAILSAFE events", ""]
    if not events:
        lines.append("None: the base never latched FAILSAFE during the mission.")
    else:
        lines += ["| t (s) | cause | action | re-armed at (s) |", "|---:|---|---|---:|"]
        for e in events:
            re_t = "-" if e.get("rearmed_t") is None else f"{e['rearmed_t']:.2f}"
            lines.append(f"| {e['t']:.2f} | {e['cause']} | {e['action']} | {re_t} |")
    lines += ["", "![path](path.png)", "", "## Per-stage latency (ms)", "",
              "| stage | median | p90 | max | n |", "|---|---:|---:|---:|---:|"]
    for r in table:
        lines.append(f"| {r['stage']} | {r['median_ms']:.1f} | {r['p90_ms']:.1f} | "
                     f"{r['max_ms']:.1f} | {r['n']} |")
    if names:
        lines += ["", "## Sample frames (green traversable, red obstacle)", ""]
        lines += [f"![{n}](frames/{n})" for n in names]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    return summary


def write_decisions(path: Path, records, t0: float, wall0: float) -> None:
    """``decisions.csv``: one row per loop step, times relative to the mission's start (``t``
    on the loop's clock, ``wall`` on the wall clock), and the odometry pose the step decided on
    (``odom_x``, ``odom_y`` m, ``odom_heading`` rad; empty without a fresh STATUS): a detour's
    analysis needs where the robot believed it was, not only what it did."""
    path.write_text(
        "t,wall,seq,healthy,traversable,ground,decision,command,v,w,mode,reason,why_not,odom_x,odom_y,odom_heading\n" + "".join(
            f"{r.t - t0:.3f},{(r.wall or wall0) - wall0:.3f},{'' if r.seq is None else r.seq},{int(r.healthy)},"
            f"{'' if r.traversable is None else int(r.traversable)},"
            f"{'' if r.ground is None else int(r.ground)},"
            f"{'' if r.decision is None else f'{r.decision:.4f}'},{r.command},{r.v:.3f},{r.w:.3f},"
            f"{r.mode},\"{r.reason}\",{getattr(r, 'why_not', '')},{_pose(r.odom)}\n" for r in records))


def _pose(odom) -> str:
    return ",," if odom is None else f"{odom[0]:.4f},{odom[1]:.4f},{odom[2]:.4f}"


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3f}"
    return str(v)


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
