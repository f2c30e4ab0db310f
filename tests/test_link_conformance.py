"""One conformance suite, run against the Python simulated base and the C firmware under simavr
(and a real base when ``STEREOTRAV_SERIAL_PORT`` names one).

Every test talks to the base through a real pseudo-terminal with the host driver, as a robot
would; the firmware runs on an emulated ATmega328P throttled to wall-clock time.
"""

from __future__ import annotations

import json
import math
import time

import pytest

from firmware_link import open_link
from firmware_link.tools import gen_vectors
from firmware_link import protocol as P
from firmware_link.errors import CommandRefused
from firmware_link.patterns import PatternKind, SearchPattern, waypoints
from link_fixtures import TARGETS

VEC = json.loads((gen_vectors.VECTOR_DIR / "protocol_vectors.json").read_text())


@pytest.fixture(params=["sim", pytest.param("firmware", marks=pytest.mark.firmware),
                        pytest.param("hw", marks=pytest.mark.serial_hw)])
def target(request):
    t = TARGETS[request.param]()
    yield t
    t.close()


@pytest.fixture
def link(target):
    # These tests watch the base work between commands, as an interactive session does: they
    # opt in to the reader-thread heartbeat (off by default; the deadman tests open their own).
    lk = open_link(target.url, auto_heartbeat_s=0.1)
    yield lk
    lk.close()


def collect(link, until, timeout_s):
    """Every STATUS until ``until(status)`` holds; raises LinkTimeout otherwise."""
    seen = []

    def pred(s):
        seen.append(s)
        return until(s)

    link.wait_status(pred, timeout_s)
    return seen


def test_boots_in_failsafe(link):
    st = link.request_status()
    assert st.state == P.State.FAILSAFE
    assert st.faults & P.Fault.BOOT
    assert st.v_mm_s == 0 and st.w_mrad_s == 0
    ack = link.hello()
    assert ack.state == P.State.FAILSAFE
    assert ack.value & 0xFFFFFFFF == st.boot_id == link.health.boot_id


def test_motion_refused_before_arm(link):
    pattern = SearchPattern(PatternKind.EXPANDING_SQUARE, 0.5, 4, 0.3)
    for call in (lambda: link.drive(0.2, 0.0, 0.5), lambda: link.search(pattern), link.go):
        with pytest.raises(CommandRefused) as info:
            call()
        assert info.value.ack.result == P.Result.NOT_ARMED
        assert info.value.ack.state == P.State.FAILSAFE
    time.sleep(0.1)
    st = link.request_status()
    assert st.state == P.State.FAILSAFE and (st.x_mm, st.y_mm, st.v_mm_s) == (0, 0, 0)


def test_stop_accepted_in_every_state(link):
    S = P.State
    assert link.stop().state == S.FAILSAFE
    link.arm()
    assert link.stop().state == S.IDLE
    assert link.drive(0.2, 0.0, 0.5).state == S.DRIVING
    assert link.stop().state == S.IDLE
    assert link.search(SearchPattern(PatternKind.SECTOR, 0.5, 9, 0.3)).state == S.PAUSED
    assert link.stop().state == S.PAUSED
    assert link.go().state == S.SEARCHING
    assert link.stop().state == S.PAUSED
    assert link.drive(0.1, 0.0, 0.5).state == S.DRIVING  # steering around an obstacle
    assert link.stop().state == S.PAUSED  # the pattern is still there to resume
    assert link.go().state == S.SEARCHING
    st = link.request_status()
    assert st.state == S.SEARCHING
    assert link.stop().state == S.PAUSED
    time.sleep(0.06)
    st = link.request_status()
    assert st.v_mm_s == 0 and st.w_mrad_s == 0


def test_search_go_stop_resume_drives_the_legs(link):
    link.set_param(P.Param.MAX_ANGULAR_MRAD_S, 5000)  # a nimble base keeps the test short
    link.set_param(P.Param.MAX_ACCEL_MM_S2, 5000)
    pattern = SearchPattern(PatternKind.EXPANDING_SQUARE, 0.2, 4, 0.8, 0.0)
    link.arm()
    ack = link.search(pattern)
    assert ack.value == 4 and ack.state == P.State.PAUSED
    assert link.go().state == P.State.SEARCHING
    track = collect(link, lambda s: s.leg >= 2 and s.along_mm >= 100, 15)
    assert link.stop().state == P.State.PAUSED
    time.sleep(0.1)  # a real drivetrain coasts a little after the motors go off
    s1 = link.request_status()
    time.sleep(0.3)
    s2 = link.request_status()
    assert s2.state == P.State.PAUSED and s1.leg == s2.leg == 2
    assert math.dist((s1.x_mm, s1.y_mm), (s2.x_mm, s2.y_mm)) <= 5  # really stopped
    assert link.go().state == P.State.SEARCHING
    first = link.request_status()
    assert first.leg == 2  # resumed where it was, not from the start
    track += collect(link, lambda s: s.state == P.State.IDLE, 20)
    end = track[-1]
    assert end.faults & P.Fault.PATTERN_DONE and end.leg == end.legs == 4
    pts = waypoints(pattern)
    assert math.dist((end.x_mm / 1000, end.y_mm / 1000), pts[-1]) <= 0.03
    for wx, wy in pts:  # the odometry passed through every corner of the pattern
        assert min(math.dist((s.x_mm / 1000, s.y_mm / 1000), (wx, wy)) for s in track) <= 0.04
    legs = [s.leg for s in track]
    assert legs == sorted(legs)


def _probe_deadman(link, quiet_s, deadman_ms):
    """Last frame, quiet for ``quiet_s``, then one GET_STATUS; judged on the base's own clock."""
    lo = link.request_status().uptime_ms  # the base handled our last frame at or after this
    hi = max(s.uptime_ms for s in list(link.statuses))  # ... and at or before this (retries)
    time.sleep(quiet_s)
    st = link.request_status()
    if st.uptime_ms - lo < deadman_ms:  # must not have fired yet
        assert st.state != P.State.FAILSAFE and not st.faults & P.Fault.DEADMAN, (lo, hi, st)
    elif st.uptime_ms - hi > deadman_ms + 5:  # the base checks at least every 5 ms
        assert st.state == P.State.FAILSAFE and st.faults & P.Fault.DEADMAN, (lo, hi, st)
        assert st.v_mm_s == 0 and st.w_mrad_s == 0
    return st.uptime_ms - lo, st


@pytest.mark.parametrize("deadman_ms", [150, 400])
def test_deadman_fires_within_50ms(target, deadman_ms):
    with open_link(target.url, auto_heartbeat_s=None) as link:
        if deadman_ms != 400:
            assert link.set_param(P.Param.DEADMAN_MS, deadman_ms) == deadman_ms
        assert link.get_param(P.Param.DEADMAN_MS) == deadman_ms
        # A loaded host may oversleep or answer late: retry with a shorter quiet until one probe
        # reached the base before its deadman (judged on the base's clock, uptime_ms), so the
        # "must not have fired yet" check really ran.
        quiet = (deadman_ms - 40) / 1000
        for _ in range(8):
            link.arm()
            early, _ = _probe_deadman(link, quiet, deadman_ms)
            if early < deadman_ms:
                break
            quiet /= 2
        link.arm()
        link.drive(0.2, 0.0, 1.0)
        late, st = _probe_deadman(link, (deadman_ms + 20) / 1000, deadman_ms)
        # (the judgement is on the base's clock; these only say the probes were informative)
        assert early < deadman_ms and late > deadman_ms + 5
        assert st.state == P.State.FAILSAFE
        # latched: frames alone do not re-arm, ARM does
        assert link.heartbeat().state == P.State.FAILSAFE
        assert link.arm().state == P.State.IDLE
        assert not link.request_status().faults & P.Fault.DEADMAN


def _poll_until_idle(link, timeout_s=2.0):
    """GET_STATUS as fast as possible until the base leaves DRIVING: [(uptime, state, v)]."""
    out = []
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        st = link.request_status()
        out.append((st.uptime_ms, st.state, st.v_mm_s, st.faults, st.x_mm))
        if st.state != P.State.DRIVING:
            return out
        time.sleep(0.002)  # dense enough; keeps the seq space from wrapping during a test
    raise AssertionError(f"still driving after {timeout_s} s")


def test_drive_ttl_expiry_stops(link):
    ttl = 250
    link.arm()
    ua = link.request_status().uptime_ms
    link.drive(0.3, 0.0, ttl / 1000)
    ub = link.request_status().uptime_ms  # the DRIVE was handled in [ua, ub]
    polls = _poll_until_idle(link)
    driving = [p for p in polls if p[1] == P.State.DRIVING]
    u_end, state, v, faults, x = polls[-1]
    assert driving and max(p[0] for p in driving) <= ub + ttl + 1  # never drives past its TTL
    assert u_end >= ua + ttl  # and did not stop early
    assert state == P.State.IDLE and faults & P.Fault.TTL_EXPIRED and v == 0
    assert any(p[2] > 0 for p in driving)
    time.sleep(0.15)  # let the wheels settle, then nothing moves any more
    x1 = link.request_status().x_mm
    assert x1 > 20  # it did move
    time.sleep(0.1)
    assert abs(link.request_status().x_mm - x1) <= 1


def test_duplicate_seq_is_acknowledged_not_executed(target):
    with open_link(target.url, auto_heartbeat_s=None) as link:
        _duplicate(link)


def _duplicate(link):
    ttl = 300
    link.arm()
    seq = (link._seq - 5) & 0xFF  # the driver reaches this seq again only after 250 commands
    frame = P.encode_frame(P.Drive(200, 0, ttl), seq)
    link.send_raw(frame)
    time.sleep(0.02)
    ub = link.request_status().uptime_ms  # the first copy was handled before this
    time.sleep(0.13)
    uc = link.request_status().uptime_ms
    link.send_raw(frame)  # a retry: must not restart the TTL
    polls = _poll_until_idle(link)
    acks = [a for a in link.acks if a.acked_seq == seq and a.acked_type == P.MsgType.DRIVE]
    assert len(acks) == 2 and all(a.ok and a.state == P.State.DRIVING for a in acks)
    # Had the retry been executed, the base would still drive until >= uc + ttl.
    driving = [p[0] for p in polls if p[1] == P.State.DRIVING]
    assert all(u <= ub + ttl + 1 for u in driving), (ub, driving)
    assert polls[-1][0] < uc + ttl, "stopped only when a re-executed DRIVE would have"
    assert polls[-1][3] & P.Fault.TTL_EXPIRED
    # a *different* frame with the same seq is a new command and runs
    link.send_raw(P.encode_frame(P.Drive(100, 0, 300), seq))
    time.sleep(0.05)
    assert link.request_status().state == P.State.DRIVING


def test_corrupt_frames_get_no_reply_and_are_counted(link):
    before = link.request_status()
    n_acks = len(link.acks)
    for v in VEC["bad_frames"]:
        link.send_raw(bytes.fromhex(v["frame_hex"]))
    link.send_raw(b"\x11\x22\x33\x00")
    time.sleep(0.1)
    after = link.request_status()
    assert after.crc_errors - before.crc_errors == len(VEC["bad_frames"]) + 1
    # no ACK for any of them: the only ACKs since are for the driver's own frames
    new = list(link.acks)[n_acks:]
    assert P.MsgType.GET_STATUS in [a.acked_type for a in new]
    assert {a.acked_type for a in new} <= {P.MsgType.GET_STATUS, P.MsgType.HEARTBEAT}
    assert after.state == P.State.FAILSAFE


def test_crc_valid_but_bad_messages_are_answered_with_a_code(link):
    for v in VEC["bad_messages"]:
        link.send_raw(bytes.fromhex(v["frame_hex"]))
    time.sleep(0.1)
    got = {a.acked_seq: a.result for a in link.acks}
    for v in VEC["bad_messages"]:
        frame = P.decode_frame(bytes.fromhex(v["frame_hex"]))
        assert got[frame.seq] == P.Result[v["ack_result"]]


def test_params(link):
    for p, (default, lo, hi) in P.PARAM_LIMITS.items():
        assert link.get_param(p) == default
    assert link.set_param(P.Param.MAX_SPEED_MM_S, 500) == 500
    assert link.get_param(P.Param.MAX_SPEED_MM_S) == 500
    with pytest.raises(CommandRefused) as info:
        link.set_param(P.Param.DEADMAN_MS, 10)
    assert info.value.ack.result == P.Result.BAD_VALUE and info.value.ack.value == 400
    with pytest.raises(CommandRefused) as info:
        link.get_param(99)
    assert info.value.ack.result == P.Result.UNKNOWN_PARAM
    with pytest.raises(CommandRefused) as info:
        link.command(P.Hello(99))
    assert info.value.ack.result == P.Result.BAD_VERSION
    # limits apply to DRIVE
    link.arm()
    link.drive(3.0, 0.0, 1.0)
    polls = _poll_until_idle(link)
    assert max(p[2] for p in polls) == 500


def _stalled_s(target, a_ms: int, b_ms: int) -> float:
    """How long the simulated base's thread was not scheduled between two uptimes (0 for the
    firmware and a real base: their timer runs whatever the host does)."""
    base = getattr(target, "base", None)
    if base is None:
        return 0.0
    a, b = base.core.boot_time + a_ms / 1000, base.core.boot_time + b_ms / 1000
    return sum(max(0.0, min(t1, b) - max(t0, a)) for t0, t1 in list(base.stalls))


def test_status_rate_and_reboot_detection(target, link):
    first = link.request_status()
    n0 = len(link.statuses)
    time.sleep(1.0)
    periodic = list(link.statuses)[n0:]
    # On the base's clock (host scheduling of the reader does not matter), over the intervals
    # the base ran: a gap longer than two periods is left out only where the simulated base's
    # thread was itself not scheduled for the excess (a loaded host; its grid then restarts).
    ups = [s.uptime_ms for s in periodic]
    kept, left_out = [], []
    for a, b in zip(ups, ups[1:]):
        if b - a > 100 and b - a - 1000 * _stalled_s(target, a, b) <= 100:
            left_out.append(b - a)
        else:
            kept.append(b - a)
    assert len(kept) >= 9, (ups, left_out)  # at least half the second measured
    rate = len(kept) / (sum(kept) / 1000)
    assert 17 <= rate <= 21, (rate, kept, left_out)  # STATUS_PERIOD_MS = 50: 20 Hz (spec 10-20)
    link.arm()
    target.reset()
    deadline = time.monotonic() + 20  # only tells "never" from "seen" (a BOOT frame away)
    while link.health.reboots == 0 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert link.health.reboots == 1
    st = link.request_status()
    assert st.state == P.State.FAILSAFE and st.faults & P.Fault.BOOT
    assert st.boot_id != first.boot_id and link.health.boot_id == st.boot_id
    assert link.arm().ok


def test_set_heading_only_while_stopped_keeps_the_position_and_steers_the_pattern(link):
    with pytest.raises(CommandRefused) as info:
        link.set_heading(1.0)
    assert info.value.ack.result == P.Result.NOT_ARMED
    link.set_param(P.Param.MAX_ANGULAR_MRAD_S, 3000)
    link.set_param(P.Param.MAX_ACCEL_MM_S2, 5000)
    link.arm()
    link.drive(0.3, 0.0, 0.3)
    time.sleep(0.5)   # driven ~0.1 m along +x, then the TTL stopped it
    before = link.request_status()
    assert before.state == P.State.IDLE and before.x_mm > 30
    ack = link.set_heading(math.pi / 2)
    assert ack.ok and ack.value == 1571 and ack.state == P.State.IDLE
    after = link.request_status()
    assert after.heading_mrad == 1571
    assert (after.x_mm, after.y_mm) == (before.x_mm, before.y_mm)   # position kept
    bad = link.command(P.SetHeading(3143), check=False)
    assert bad.result == P.Result.BAD_VALUE and link.request_status().heading_mrad == 1571
    link.drive(0.0, 0.5, 1.0)
    time.sleep(0.3)
    moving = link.command(P.SetHeading(0), check=False)
    assert moving.result == P.Result.NOT_STOPPED and moving.state == P.State.DRIVING
    link.stop()
    time.sleep(0.1)
    h = link.request_status().heading_mrad
    assert h > 1571   # it turned on from the set heading, not from 0
    # The pattern follower steers on the heading set: told it faces -y while the pattern's
    # first leg is +x, it turns left (CCW) on the spot before it drives.
    link.search(SearchPattern(PatternKind.EXPANDING_SQUARE, 0.3, 1, 0.3, 0.0))
    assert link.set_heading(-math.pi / 2).state == P.State.PAUSED
    link.go()
    track = collect(link, lambda s: s.v_mm_s > 0, 5)
    turning = [s for s in track if s.w_mrad_s != 0 and s.v_mm_s == 0]
    assert turning and all(s.w_mrad_s > 0 for s in turning)
    assert abs(track[-1].heading_mrad) <= 200   # facing the leg (+x) when it drives
    link.stop()
