"""``robot.tools.stop_causes``: which part stopped each recorded frame, and the world's truth.

The pure parts (the parts list, the truth buckets, the table) on stand-in outputs; the replay on
a short recorded terrain run: it reproduces the run's own verdicts and names a part for every
frame the run stopped on."""

from __future__ import annotations

import csv
import math
from collections import Counter
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from robot.tools.stop_causes import (classifier_stops, main, replay, stop_parts, tabulate,
                                     truth_bucket, turned_since)

RULE = {"kind": "missing_floor_mount", "feature_index": 2, "min_value": 0.5, "distance_m": 0.5,
        "cap": -1.0}


def _out(**kw):
    base = dict(traversable=False, classifier_traversable=True, decision=1.0, vetoes=(),
                remembered_m=float("inf"), slope_go_held=False)
    base.update(kw)
    return SimpleNamespace(**base)


def test_a_go_has_no_parts() -> None:
    assert stop_parts(_out(traversable=True), 0.32, RULE, np.ones((1, 3)), 0.5) == []


def test_the_svm_below_its_threshold_is_named_with_nothing_else() -> None:
    out = _out(classifier_traversable=False, decision=0.1)
    assert stop_parts(out, 0.32, RULE, np.ones((1, 3)), 0.5) == ["svm"]


def test_the_rule_alone_when_the_cap_hides_the_svm_and_both_when_the_svm_is_below_it() -> None:
    feats = np.array([[1.0, 1.0, 0.3]])
    capped = _out(classifier_traversable=False, decision=-1.0)
    assert stop_parts(capped, 0.32, RULE, feats, 0.5) == ["rule"]
    below = _out(classifier_traversable=False, decision=-1.7)
    assert stop_parts(below, 0.32, RULE, feats, 0.5) == ["rule", "svm"]


def test_vetoes_and_the_memory_within_the_stop_distance_are_named() -> None:
    out = _out(vetoes=("obstacle-in-corridor",), remembered_m=0.45)
    assert stop_parts(out, 0.32, RULE, np.ones((1, 3)), 0.5) == ["obstacle-in-corridor", "remembered"]
    held = _out(vetoes=("remembered-negative",), remembered_m=0.45)
    assert stop_parts(held, 0.32, RULE, np.ones((1, 3)), 0.5) == ["remembered-negative"]
    far = _out(vetoes=("negative-obstacle",), remembered_m=0.8)
    assert stop_parts(far, 0.32, RULE, np.ones((1, 3)), 0.5) == ["negative-obstacle"]


def test_truth_buckets_and_the_table() -> None:
    assert [truth_bucket(d) for d in (None, float("inf"), 0.2, 0.5, 0.99, 1.0)] == \
        ["clear", "clear", "<0.5", "<1", "<1", "clear"]
    recs = [dict(traversable=False, parts=["svm"], truth="<1"),
            dict(traversable=False, parts=["svm"], truth="<1"),
            dict(traversable=True, parts=[], truth="clear"),
            dict(traversable=False, parts=["remembered"], truth="<0.5")]
    assert tabulate(recs) == Counter({("svm", "<1"): 2, ("remembered", "<0.5"): 1})


def test_the_turn_is_measured_from_the_last_pose_the_turn_from_distance_away() -> None:
    # driven 1 m along +x in 0.1 m steps, then turned in place to +y in three steps
    track = [(0.1 * i, 0.0, 0.0) for i in range(11)]
    turn = [(1.0, 0.0, a) for a in (0.5, 1.0, math.pi / 2)]
    assert turned_since(track) == 0.0
    assert turned_since(track + turn) == pytest.approx(90.0)
    # then driven 0.5 m along +y: the last pose 0.3 m back was already facing +y
    on = [(1.0, 0.1 * i, math.pi / 2) for i in range(1, 6)]
    assert turned_since(track + turn + on) == pytest.approx(0.0)
    # a turn across the +-pi seam is its short way round
    seam = turned_since([(0.0, 0.0, 3.1), (0.0, 0.0, -3.1)])
    assert seam == pytest.approx(math.degrees(2 * math.pi - 6.2))
    # never 0.3 m from the start: from the start's heading
    assert turned_since([(0.0, 0.0, 0.0), (0.1, 0.0, 1.0)]) == pytest.approx(math.degrees(1.0))
    assert turned_since([]) == 0.0


def test_only_the_classifiers_own_stops_are_split_by_turn_and_vouched_floor() -> None:
    def rec(parts, turned, vouched, traversable=False):
        return dict(traversable=traversable, parts=parts, turned_deg=turned, vouched=vouched)
    recs = [rec(["svm"], 90.0, 0.0), rec(["rule", "svm"], 60.0, 0.4), rec(["rule"], 45.0, 1.0),
            rec(["svm"], 10.0, 0.0), rec(["svm", "negative-obstacle"], 90.0, 0.0),
            rec([], 90.0, 0.0, traversable=True), rec(["remembered"], 90.0, 0.0)]
    assert classifier_stops(recs) == Counter({(True, "none"): 1, (True, "part"): 1,
                                              (True, "all"): 1, (False, "none"): 1})


@pytest.mark.slow
def test_the_replay_of_a_recorded_terrain_run_agrees_with_it_and_names_every_stop(tmp_path, capsys) -> None:
    from robot.cli import main as cli

    mcap, out = tmp_path / "run.mcap", tmp_path / "report"
    assert cli(["run", "--duration", "3", "--quiet", "--out", str(out), "--record", str(mcap),
                "--world", "terrain", "--seed", "23"]) == 0
    rows = list(csv.DictReader(open(out / "decisions.csv")))
    recs = replay(mcap, out, 0.0, "terrain", 23)
    assert len(recs) == len([r for r in rows if r["seq"]]) > 20
    assert all(r["traversable"] == r["logged_traversable"] for r in recs)
    assert all(r["parts"] for r in recs if not r["traversable"])
    assert all(r["truth"] in ("clear", "<1", "<0.5") for r in recs)
    assert all(0.0 <= r["vouched"] <= 1.0 and 0.0 <= r["turned_deg"] <= 180.0 for r in recs)
    assert main([str(mcap), str(out), "--world", "terrain", "--seed", "23"]) == 0
    assert f"the replay agrees with the run on {len(recs)}" in capsys.readouterr().out
