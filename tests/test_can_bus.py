"""CopyingVirtualBus against python-can's own virtual bus, back to back on one channel; BusLink's dispatch."""

from __future__ import annotations

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hw_bridge.can_bus import BusLink, CopyingVirtualBus
from hw_bridge.errors import BridgeError
from hw_bridge.topology import BusSpec

FIELDS = ("arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "dlc", "data", "is_fd")
FIELDS += ("bitrate_switch", "error_state_indicator", "channel", "is_rx")

FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
frames = st.builds(
    lambda cob, data, fd: can.Message(
        arbitration_id=cob, data=data, is_fd=fd, bitrate_switch=fd, is_extended_id=False, dlc=len(data)
    ),
    st.integers(0, 0x7FF),
    st.sampled_from(FD_LENGTHS).flatmap(lambda n: st.binary(min_size=n, max_size=n)),
    st.booleans(),
).filter(lambda m: m.is_fd or len(m.data) <= 8)


@pytest.fixture
def pair():
    ours = CopyingVirtualBus(channel="copying-test")
    theirs = can.Bus(interface="virtual", channel="copying-test")
    yield ours, theirs
    ours.shutdown()
    theirs.shutdown()


def received_fields(msg: can.Message) -> tuple:
    return tuple(getattr(msg, f) for f in FIELDS)


@given(frame=frames)
def test_a_frame_arrives_as_python_cans_virtual_bus_delivers_it(frame):
    ours = CopyingVirtualBus(channel="copying-prop")
    theirs = can.Bus(interface="virtual", channel="copying-prop")
    plain = can.Bus(interface="virtual", channel="copying-prop")
    try:
        ours.send(frame)  # to theirs and plain
        from_ours = theirs.recv(1.0)
        plain.recv(1.0)
        plain.send(frame)  # python-can's own send, to ours and theirs
        from_plain = theirs.recv(1.0)
        ours.recv(1.0)
        assert received_fields(from_ours) == received_fields(from_plain)
        assert from_ours is not frame and from_ours.data is not frame.data
    finally:
        for bus in (ours, theirs, plain):
            bus.shutdown()


def test_the_sender_may_reuse_its_message(pair):
    """hw_bridge reuses one Message per COB-ID: what was sent must not change with it."""
    ours, theirs = pair
    msg = can.Message(arbitration_id=0x181, data=b"\x01\x02", is_extended_id=False)
    ours.send(msg)
    msg.data[0] = 0xFF
    ours.send(msg)
    assert theirs.recv(1.0).data == bytearray(b"\x01\x02")
    assert theirs.recv(1.0).data == bytearray(b"\xff\x02")
    assert theirs.recv(0.0) is None


def test_own_messages_only_when_asked():
    quiet = CopyingVirtualBus(channel="copying-own")
    echo = CopyingVirtualBus(channel="copying-own-2", receive_own_messages=True)
    try:
        quiet.send(can.Message(arbitration_id=1, is_extended_id=False))
        assert quiet.recv(0.0) is None
        echo.send(can.Message(arbitration_id=2, is_extended_id=False))
        own = echo.recv(1.0)
        assert own.arbitration_id == 2 and not own.is_rx
    finally:
        quiet.shutdown()
        echo.shutdown()


def test_a_closed_bus_refuses_to_send(pair):
    ours, _ = pair
    ours.shutdown()
    with pytest.raises(can.CanOperationError):
        ours.send(can.Message(arbitration_id=1, is_extended_id=False))


def test_filters_apply_as_on_any_bus(pair):
    """With filters set, recv takes BusABC's filtering path; without, the queue's frames as they came."""
    ours, theirs = pair
    ours.set_filters([{"can_id": 0x181, "can_mask": 0x7FF, "extended": False}])
    for cob in (0x201, 0x181):
        theirs.send(can.Message(arbitration_id=cob, is_extended_id=False))
    assert ours.recv(1.0).arbitration_id == 0x181
    assert ours.recv(0.0) is None
    ours.set_filters(None)
    theirs.send(can.Message(arbitration_id=0x201, is_extended_id=False))
    assert ours.recv(1.0).arbitration_id == 0x201


def test_an_rx_queue_size_is_refused():
    with pytest.raises(BridgeError, match="rx_queue_size 4"):
        CopyingVirtualBus(channel="copying-bounded", rx_queue_size=4)


def test_a_channel_python_can_refuses_is_a_bridge_error_naming_the_bus(monkeypatch):
    def refuse(**kwargs):
        raise ValueError(f"channel {kwargs['channel']!r} could not be determined")  # as python-can documents

    monkeypatch.setattr(can, "Bus", refuse)
    link = BusLink(BusSpec("b", "slcan", "nowhere", 1_000_000, False, None))
    with pytest.raises(BridgeError, match="bus b: cannot open slcan:nowhere: channel 'nowhere' could not be"):
        link.connect()


def test_a_failing_handler_is_logged_and_the_link_receives_on(caplog):
    link = BusLink(BusSpec("b", "virtual", "copying-link", 1_000_000, False, None))
    sender = can.Bus(interface="virtual", channel="copying-link")
    seen = []
    try:
        link.connect()
        link.take_over()
        link.subscribe(0x181, lambda _c, _d, _t: 1 / 0)
        link.subscribe(0x182, lambda c, d, _t: seen.append((c, bytes(d))))
        for cob in (0x181, 0x182):
            sender.send(can.Message(arbitration_id=cob, data=b"\x07", is_extended_id=False))
        assert link.receive(1.0) and link.receive(1.0)
        assert seen == [(0x182, b"\x07")]
        assert "COB-ID 0x181" in caplog.text and "division by zero" in caplog.text
        assert link.counter.stats().received == 2 and link.counter.stats().unknown == 0
    finally:
        sender.shutdown()
        link.disconnect()
