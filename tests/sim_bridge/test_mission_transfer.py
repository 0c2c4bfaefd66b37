"""The PX4 mission-protocol state machine, pure: every path of an upload, a download, the timers,
PX4's answers to bad input, and properties over random message sequences (hypothesis)."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from sim_bridge.core.mission_store import MissionResult, MissionStore, MissionType, WireItem
from sim_bridge.core.mission_transfer import (
    PROTOCOL_TIMEOUT_S,
    RETRY_TIMEOUT_S,
    MissionTransfer,
    Out,
    Progress,
    ProgressReporter,
    State,
    TransferLock,
)

GCS = (255, 190)
OTHER = (42, 1)
NAN = math.nan
LAT, LON = 47.3977420, 8.5455940


def wp(seq: int, n: int = 0, mission_type: int = 0, command: int = 16, frame: int = 6,
       current: int = 0) -> WireItem:
    """A MISSION_ITEM_INT-like waypoint about 1 m north per ``n``."""
    return WireItem(seq, frame, command, current, 1, 0.0, 0.5, 0.0, NAN,
                    round((LAT + n * 9e-6) * 1e7), round(LON * 1e7), 5.0, mission_type)


def acks(outs: list[Out]) -> list[int]:
    return [o.result for o in outs if o.kind == "ack"]


def kinds(outs: list[Out]) -> list[str]:
    return [o.kind for o in outs]


def upload(tr: MissionTransfer, n: int, t: float = 0.0, mission_type: int = 0,
           sender: tuple[int, int] = GCS) -> list[Out]:
    """Run a whole int-mode upload of ``n`` waypoints; return the last answer."""
    outs = tr.on_count(t, sender, n, mission_type)
    for i in range(n):
        assert outs[-1].kind == "request" and outs[-1].seq == i
        outs = tr.on_item(t, sender, wp(i, i, mission_type, current=int(i == 0)), True)
    return outs


def fresh() -> tuple[MissionStore, TransferLock, MissionTransfer]:
    store, lock = MissionStore(), TransferLock()
    return store, lock, MissionTransfer(store, lock)


# ---------------------------------------------------------------------- upload


def test_upload_starts_in_float_mode_and_switches_on_int_items() -> None:
    store, _, tr = fresh()
    outs = tr.on_count(0.0, GCS, 3, 0)
    assert outs == [Out("request", GCS, 0, seq=0, int_mode=False)]  # PX4 starts in float mode
    outs = tr.on_item(0.0, GCS, wp(0, current=1), True)
    assert outs[0].kind == "request" and outs[0].int_mode and outs[0].seq == 1
    outs = tr.on_item(0.0, GCS, wp(1, 1), True)
    outs = tr.on_item(0.0, GCS, wp(2, 2), True)
    assert acks(outs) == [MissionResult.ACCEPTED]
    assert tr.state is State.IDLE and store.count(MissionType.MISSION) == 3
    assert store.items(MissionType.MISSION)[1].x == LAT + 9e-6


def test_ack_unsupported_toggles_the_request_type_as_mavsdk_needs() -> None:
    _, _, tr = fresh()
    assert not tr.on_count(0.0, GCS, 1, 0)[0].int_mode
    outs = tr.on_ack(0.0, GCS, MissionResult.UNSUPPORTED, 0)  # MAVSDK nacks MISSION_REQUEST
    assert outs == [Out("request", GCS, 0, seq=0, int_mode=True)]


def test_count_zero_clears_and_65535_is_no_space_keeping_the_mission() -> None:
    store, lock, tr = fresh()
    upload(tr, 2)
    assert acks(tr.on_count(1.0, GCS, 65535, 0)) == [MissionResult.NO_SPACE]
    assert store.count(MissionType.MISSION) == 2 and not lock.busy
    assert acks(tr.on_count(1.0, GCS, 10001, 0)) == [MissionResult.NO_SPACE]  # SITL's 10000
    assert acks(tr.on_count(1.0, GCS, 65, 1)) == [MissionResult.NO_SPACE]  # 64 fence points
    assert acks(tr.on_count(1.0, GCS, 33, 2)) == [MissionResult.NO_SPACE]  # 32 rally points
    assert acks(tr.on_count(2.0, GCS, 0, 0)) == [MissionResult.ACCEPTED]
    assert store.count(MissionType.MISSION) == 0 and tr.state is State.IDLE


def test_out_of_order_item_is_ignored_and_the_request_repeated() -> None:
    store, _, tr = fresh()
    tr.on_count(0.0, GCS, 3, 0)
    tr.on_item(0.0, GCS, wp(0), True)
    assert tr.on_item(0.1, GCS, wp(2), True) == []  # seq 1 expected: silently ignored
    assert tr.tick(0.1 + RETRY_TIMEOUT_S / 2) == []
    again = tr.tick(0.0 + RETRY_TIMEOUT_S + 0.01)
    assert again == [Out("request", GCS, 0, seq=1, int_mode=True)]
    assert store.count(MissionType.MISSION) == 0


def test_upload_abandoned_half_way_times_out_and_keeps_the_previous_mission() -> None:
    store, lock, tr = fresh()
    upload(tr, 2)
    before = store.items(MissionType.MISSION)
    tr.on_count(10.0, GCS, 4, 0)
    tr.on_item(10.0, GCS, wp(0, 7), True)
    t = 10.0
    retries = 0
    while tr.state is State.GETLIST:
        t += 0.05
        outs = tr.tick(t)
        retries += kinds(outs).count("request")
        assert "ack" not in kinds(outs)  # PX4 never ACKs an abandoned upload
    assert t - 10.0 == pytest_approx(PROTOCOL_TIMEOUT_S, 0.1)
    assert retries >= int(PROTOCOL_TIMEOUT_S / RETRY_TIMEOUT_S) - 2
    assert store.items(MissionType.MISSION) == before and not lock.busy
    assert acks(upload(tr, 1, t + 1.0)) == [MissionResult.ACCEPTED]  # a new upload may start


def pytest_approx(value: float, tol: float) -> object:
    import pytest

    return pytest.approx(value, abs=tol)


def test_unsupported_command_and_frame_abort_with_px4_codes() -> None:
    store, lock, tr = fresh()
    upload(tr, 1)
    tr.on_count(1.0, GCS, 2, 0)
    outs = tr.on_item(1.0, GCS, wp(0, command=9999), True)
    assert acks(outs) == [MissionResult.UNSUPPORTED] and tr.state is State.IDLE
    tr.on_count(2.0, GCS, 2, 0)
    outs = tr.on_item(2.0, GCS, wp(0, frame=1), True)  # MAV_FRAME_LOCAL_NED
    assert acks(outs) == [MissionResult.UNSUPPORTED_FRAME]
    tr.on_count(3.0, GCS, 2, 0)
    outs = tr.on_item(3.0, GCS, wp(0, frame=3), False)  # float item, int x/y: a huge latitude
    assert acks(outs) == [MissionResult.INVALID]
    assert store.count(MissionType.MISSION) == 1 and not lock.busy


def test_fence_items_in_a_mission_and_short_polygons_are_errors() -> None:
    store, _, tr = fresh()
    tr.on_count(0.0, GCS, 1, 0)
    assert acks(tr.on_item(0.0, GCS, wp(0, command=5003), True)) == [MissionResult.ERROR]
    tr.on_count(1.0, GCS, 2, 1)
    poly = WireItem(0, 5, 5001, 0, 0, 2.0, 0, 0, 0, round(LAT * 1e7), round(LON * 1e7), 0, 1)
    assert acks(tr.on_item(1.0, GCS, poly, True)) == [MissionResult.ERROR]
    assert store.count(MissionType.FENCE) == 0


def test_wrong_mission_type_item_is_an_error_but_the_upload_goes_on() -> None:
    _, _, tr = fresh()
    tr.on_count(0.0, GCS, 1, 0)
    assert acks(tr.on_item(0.0, GCS, wp(0, mission_type=2), True)) == [MissionResult.ERROR]
    assert tr.state is State.GETLIST


def test_one_upload_at_a_time_across_links_and_partners() -> None:
    store, lock = MissionStore(), TransferLock()
    a, b = MissionTransfer(store, lock), MissionTransfer(store, lock)
    a.on_count(0.0, GCS, 2, 0)
    assert acks(b.on_count(0.0, GCS, 1, 0)) == [MissionResult.ERROR]
    assert acks(a.on_count(0.0, OTHER, 1, 0)) == [MissionResult.ERROR]  # another partner
    assert a.on_count(0.1, GCS, 2, 0)[0].kind == "request"  # same partner, first item lost
    a.on_item(0.2, GCS, wp(0), True)
    busy = a.on_count(0.3, GCS, 2, 0)
    assert acks(busy) == [MissionResult.ERROR] and busy[0].kind == "statustext"


def test_duplicate_last_item_after_the_ack_is_acked_again() -> None:
    _, _, tr = fresh()
    upload(tr, 2)
    assert acks(tr.on_item(1.0, GCS, wp(1, 1), True)) == [MissionResult.ACCEPTED]
    assert acks(tr.on_item(1.0, GCS, wp(0), True)) == [MissionResult.ERROR]


def test_identical_reupload_keeps_the_current_item_a_new_one_resets_it() -> None:
    store, _, tr = fresh()
    upload(tr, 3)
    assert store.set_current(2)
    upload(tr, 3, 1.0)
    assert store.current_seq == 2
    tr.on_count(2.0, GCS, 1, 0)
    tr.on_item(2.0, GCS, wp(0, 5, current=1), True)
    assert store.current_seq == 0 and store.count(MissionType.MISSION) == 1


# ---------------------------------------------------------------------- download and others


def test_download_serves_count_items_in_the_request_mode_and_ends_on_ack() -> None:
    store, _, tr = fresh()
    upload(tr, 2)
    dl = MissionTransfer(store, tr.lock)
    assert dl.on_request_list(1.0, GCS, 0) == [Out("count", GCS, 0, count=2)]
    first = dl.on_request(1.0, GCS, 0, 0, True)
    assert first[0].kind == "item" and first[0].current and first[0].int_mode
    again = dl.on_request(1.1, GCS, 0, 0, True)  # a repeated request is served again
    assert again[0].seq == 0
    second = dl.on_request(1.2, GCS, 1, 0, False)
    assert second[0].seq == 1 and not second[0].int_mode and not second[0].current
    assert dl.on_ack(1.3, GCS, 0, 0) == [] and dl.state is State.IDLE


def test_download_of_an_unexpected_item_is_an_error() -> None:
    _store, _, tr = fresh()
    upload(tr, 3)
    tr.on_request_list(1.0, GCS, 0)
    assert acks(tr.on_request(1.0, GCS, 2, 0, True)) == [MissionResult.ERROR]
    assert tr.state is State.IDLE


def test_download_of_empty_lists_and_abandoned_downloads() -> None:
    _store, _, tr = fresh()
    assert tr.on_request_list(0.0, GCS, 1)[0].count == 0
    assert tr.on_request_list(0.0, GCS, 2)[0].count == 0
    assert acks(tr.on_count(0.5, GCS, 1, 0)) == [MissionResult.ERROR]  # still sending the list
    tr.on_ack(0.6, GCS, 0, 2)  # the client acknowledges the empty list: idle again
    upload(tr, 1, 1.0)
    tr.on_request_list(2.0, GCS, 0)
    tr.on_request(2.0, GCS, 0, 0, True)  # the ACK never comes
    assert tr.on_request_list(3.0, GCS, 0)[0].kind == "count"  # a new download may start
    assert tr.tick(3.0 + PROTOCOL_TIMEOUT_S + 0.1)[0].text == "Operation timeout"


def test_clear_all_and_set_current() -> None:
    store, _, tr = fresh()
    upload(tr, 3)
    upload(tr, 2, mission_type=2)
    assert tr.on_set_current(1.0, GCS, 1) == [] and store.current_seq == 1
    assert tr.on_set_current(1.0, GCS, 7)[0].kind == "statustext"
    assert acks(tr.on_clear_all(2.0, GCS, 0)) == [MissionResult.ACCEPTED]
    assert store.count(MissionType.MISSION) == 0 and store.count(MissionType.RALLY) == 2
    assert acks(tr.on_clear_all(2.0, GCS, 255)) == [MissionResult.ACCEPTED]
    assert store.count(MissionType.RALLY) == 0


# ---------------------------------------------------------------------- properties

partners = st.sampled_from([GCS, OTHER])
events = st.one_of(
    st.tuples(st.just("count"), partners, st.sampled_from([0, 1, 2, 3, 65, 65535]),
              st.sampled_from([0, 1, 2, 7])),
    st.tuples(st.just("item"), partners, st.integers(0, 4), st.sampled_from([16, 22, 5001, 9]),
              st.sampled_from([0, 1, 2, 6, 7]), st.sampled_from([0, 1, 2]), st.booleans()),
    st.tuples(st.just("ack"), partners, st.sampled_from([0, 1, 3, 15]), st.sampled_from([0, 1])),
    st.tuples(st.just("list"), partners, st.sampled_from([0, 1, 2])),
    st.tuples(st.just("request"), partners, st.integers(0, 4), st.sampled_from([0, 1]),
              st.booleans()),
    st.tuples(st.just("clear"), partners, st.sampled_from([0, 1, 2, 255])),
    st.tuples(st.just("tick"), st.floats(0.0, 3.0)),
)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 1), events), max_size=60))
def test_random_message_sequences_never_crash_and_never_leave_a_partial_list(script) -> None:
    store, lock = MissionStore(), TransferLock()
    links = [MissionTransfer(store, lock), MissionTransfer(store, lock)]
    t = 0.0
    for link_i, ev in script:
        tr = links[link_i]
        before = {k: store.items(k) for k in (0, 1, 2)}
        kind = ev[0]
        if kind == "count":
            outs = tr.on_count(t, ev[1], ev[2], ev[3])
        elif kind == "item":
            outs = tr.on_item(t, ev[1], wp(ev[2], ev[2], ev[5], ev[3], ev[4]), ev[6])
        elif kind == "ack":
            outs = tr.on_ack(t, ev[1], ev[2], ev[3])
        elif kind == "list":
            outs = tr.on_request_list(t, ev[1], ev[2])
        elif kind == "request":
            outs = tr.on_request(t, ev[1], ev[2], ev[3], ev[4])
        elif kind == "clear":
            outs = tr.on_clear_all(t, ev[1], ev[2])
        else:
            t += ev[1]
            outs = links[0].tick(t) + links[1].tick(t)
        results = set(acks(outs))
        assert results <= {int(r) for r in MissionResult}
        changed = [k for k in (0, 1, 2) if store.items(k) != before[k]]
        if changed:
            # a list changes only with the ACCEPTED of a whole upload, a count 0 or a clear
            assert MissionResult.ACCEPTED in results
            if kind == "item":
                assert len(store.items(changed[0])) == ev[2] + 1
        for link in links:
            if link.state is State.GETLIST:
                assert lock.holder is link
        for o in outs:
            if o.kind == "item":
                assert o.item is not None and 0 <= o.seq < len(store.items(o.mission_type))
    t += PROTOCOL_TIMEOUT_S + 1.0
    for link in links:
        link.tick(t)
        link.tick(t + RETRY_TIMEOUT_S + PROTOCOL_TIMEOUT_S + 1.0)
    assert all(link.state is State.IDLE for link in links) and not lock.busy


# ---------------------------------------------------------------------- MISSION_CURRENT timing


def test_progress_reporter_sends_on_change_and_at_one_hertz() -> None:
    rep = ProgressReporter()
    p0 = Progress(0, 3, -1, 2)
    first = rep.tick(0.0, p0)
    assert first == []  # the first result counts as a change of nothing visible
    slow = rep.tick(0.5, p0)
    assert kinds(slow) == ["current"] and slow[0].count == 3 and slow[0].mission_state == 2
    assert rep.tick(0.9, p0) == []
    moved = rep.tick(1.0, Progress(1, 3, 0, 3))
    assert kinds(moved) == ["current", "reached"] and moved[1].seq == 0
    repeats = sum(kinds(rep.tick(1.0 + k * 1.0, Progress(1, 3, 0, 3))).count("reached")
                  for k in range(1, 20))
    assert repeats == 10  # PX4 repeats the last ITEM_REACHED ten times
    empty = ProgressReporter()
    empty.tick(0.0, Progress(0, 0, -1, 0))
    assert empty.tick(1.0, Progress(0, 0, -1, 0))[0].count == 65535  # no mission: total 65535
