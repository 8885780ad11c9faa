"""CiA 402 state machine: against tables written here from CiA 402-2, independently of hw_bridge.cia402."""

from __future__ import annotations

import pytest

from hw_bridge.cia402 import (
    HOLD,
    TRANSITIONS,
    TRANSITIONS_QUICK_STOP_HOLD,
    Command,
    DriveStateMachine,
    State,
    command_of,
    next_command,
    state_of,
    statusword,
)
from hw_bridge.errors import ProtocolError

S, C = State, Command
NRTSO, SOD, RTSO, SO, OE, QSA, FRA, FLT = (
    S.NOT_READY_TO_SWITCH_ON,
    S.SWITCH_ON_DISABLED,
    S.READY_TO_SWITCH_ON,
    S.SWITCHED_ON,
    S.OPERATION_ENABLED,
    S.QUICK_STOP_ACTIVE,
    S.FAULT_REACTION_ACTIVE,
    S.FAULT,
)

# CiA 402-2 figure "state machine": the state after each command ("." = unchanged), quick stop option
# code 2. Columns: shutdown, switch on (= disable operation), enable operation, disable voltage, quick stop,
# fault reset (rising edge).
COLUMNS = (C.SHUTDOWN, C.SWITCH_ON, C.ENABLE_OPERATION, C.DISABLE_VOLTAGE, C.QUICK_STOP, C.FAULT_RESET)
EXPECTED = {
    NRTSO: (".", ".", ".", ".", ".", "."),
    SOD: (RTSO, ".", ".", ".", ".", "."),  # 2
    RTSO: (".", SO, OE, SOD, SOD, "."),  # 3, 3+4, 7, 7
    SO: (RTSO, ".", OE, SOD, SOD, "."),  # 6, 4, 10, 10
    OE: (RTSO, SO, ".", SOD, QSA, "."),  # 8, 5, 9, 11
    QSA: (".", ".", ".", SOD, ".", "."),  # 12
    FRA: (".", ".", ".", ".", ".", "."),
    FLT: (".", ".", ".", ".", ".", SOD),  # 15
}

# CiA 402-2 table "command coding", bits 7 3 2 1 0, x = don't care.
CODING = {
    C.SHUTDOWN: "0x110",
    C.SWITCH_ON: "00111",
    C.ENABLE_OPERATION: "01111",
    C.DISABLE_VOLTAGE: "0xx0x",
    C.QUICK_STOP: "0x01x",
    C.FAULT_RESET: "1xxxx",
}
STATUS = {  # bits 6 5 3 2 1 0 of the statusword, x = don't care
    NRTSO: "0x0000",
    SOD: "1x0000",
    RTSO: "010001",
    SO: "010011",
    OE: "010111",
    QSA: "000111",
    FRA: "0x1111",
    FLT: "0x1000",
}


def matches(word: int, pattern: str, bits: tuple[int, ...]) -> bool:
    return all(p == "x" or int(p) == (word >> b) & 1 for p, b in zip(pattern, bits, strict=True))


def drive_in(state: State, quick_stop_option_code: int = 2) -> DriveStateMachine:
    """A drive brought to `state` the way a bus would: controlwords, faults and ticks."""
    drive = DriveStateMachine(quick_stop_option_code)
    path = {
        NRTSO: (),
        SOD: ("tick",),
        RTSO: ("tick", 0x06),
        SO: ("tick", 0x06, 0x07),
        OE: ("tick", 0x06, 0x07, 0x0F),
        QSA: ("tick", 0x06, 0x07, 0x0F, 0x02),
        FRA: ("tick", "fault"),
        FLT: ("tick", "fault", "tick"),
    }[state]
    for step in path:
        if step == "tick":
            drive.tick(stopped=False)
        elif step == "fault":
            drive.on_fault()
        else:
            drive.on_controlword(step)
    assert drive.state is state
    return drive


@pytest.mark.parametrize("state", list(State))
@pytest.mark.parametrize("column", range(len(COLUMNS)))
def test_transitions_match_cia402(state: State, column: int) -> None:
    command = COLUMNS[column]
    expected = state if EXPECTED[state][column] == "." else EXPECTED[state][column]
    assert TRANSITIONS.get((state, command), state) is expected
    drive = drive_in(state)
    assert drive.on_controlword(command.value) is expected
    assert drive.state is expected


def test_disable_operation_is_switch_on_on_the_wire() -> None:
    assert C.DISABLE_OPERATION is C.SWITCH_ON
    assert drive_in(OE).on_controlword(C.DISABLE_OPERATION.value) is SO


def test_transition_16_only_with_a_holding_quick_stop_option() -> None:
    assert set(TRANSITIONS_QUICK_STOP_HOLD.items()) - set(TRANSITIONS.items()) == {((QSA, C.ENABLE_OPERATION), OE)}
    drive = drive_in(QSA, quick_stop_option_code=6)
    assert drive.tick(stopped=True) is QSA  # 5..8: stay in Quick stop active
    assert drive.on_controlword(0x0F) is OE  # 16
    assert drive_in(QSA).tick(stopped=True) is SOD  # default 2: 12 once stopped
    with pytest.raises(ProtocolError, match="0x605A"):
        DriveStateMachine(0)


def test_command_of_every_controlword() -> None:
    for word in range(1 << 16):
        expected = [c for c, p in CODING.items() if matches(word, p, (7, 3, 2, 1, 0))]
        assert len(expected) == 1, hex(word)
        assert command_of(word) is expected[0]
    for command in Command:
        assert command_of(command.value) is command


@pytest.mark.parametrize("state", list(State))
def test_statusword_round_trip(state: State) -> None:
    for flags in range(16):
        kwargs = dict(
            voltage_enabled=bool(flags & 1),
            warning=bool(flags & 2),
            remote=bool(flags & 4),
            target_reached=bool(flags & 8),
        )
        word = statusword(state, **kwargs)
        assert state_of(word) is state
        assert matches(word, STATUS[state], (6, 5, 3, 2, 1, 0))
        assert [bool(word >> b & 1) for b in (4, 7, 9, 10)] == list(kwargs.values())
    assert drive_in(state).statusword == statusword(state)


def test_state_of_every_state_bit_combination() -> None:
    for low in range(0x80):
        expected = [s for s, p in STATUS.items() if matches(low, p, (6, 5, 3, 2, 1, 0))]
        for high in (0x0000, 0x0690, 0xFF90):  # bits 4, 7 and above never change the state
            word = high | low
            if expected:
                assert [state_of(word)] == expected, hex(word)
            else:
                with pytest.raises(ProtocolError, match=f"0x{word:04X}"):
                    state_of(word)


def test_fault_reset_needs_a_rising_edge() -> None:
    drive = drive_in(SOD)
    drive.on_controlword(0x80)  # bit 7 high before the fault: no edge left for the reset
    drive.on_fault()
    assert drive.tick(stopped=False) is FLT
    assert drive.on_controlword(0x80) is FLT
    assert drive.on_controlword(0x8F) is FLT  # bit 7 still high; bits 0..3 ignored meanwhile
    assert drive.on_controlword(0x00) is FLT
    assert drive.on_controlword(0x8F) is SOD  # the edge, whatever bits 0..3 say
    for state in (SOD, RTSO, SO, OE):  # an edge outside Fault does nothing
        assert drive_in(state).on_controlword(0x80) is state


def test_faults_quick_stop_and_torque() -> None:
    for state in State:
        assert drive_in(state).torque_enabled is (state is OE)
        expected = FLT if state is FLT else FRA
        assert drive_in(state).on_fault() is expected  # 13
        assert drive_in(state).quick_stop() is (QSA if state is OE else state)
    drive = drive_in(QSA)
    assert drive.tick(stopped=False) is QSA  # still ramping down
    assert drive.tick(stopped=True) is SOD
    assert DriveStateMachine().state is NRTSO


REST = {  # where a master's plan may leave a drive, per (target, reset_faults)
    (OE, True): {OE},
    (OE, False): {OE, FLT},
    (SOD, True): {SOD},
    (SOD, False): {SOD, FLT},
    (QSA, True): {QSA, SOD, FLT},
    (QSA, False): {QSA, SOD, FLT},
}


@pytest.mark.parametrize("start", list(State))
@pytest.mark.parametrize(("target", "reset_faults"), list(REST))
@pytest.mark.parametrize("stopped", [True, False])
def test_next_command_reaches_the_target(start: State, target: State, reset_faults: bool, stopped: bool) -> None:
    drive = drive_in(start)
    commands, states = 0, []
    for _ in range(6):  # one controlword, then one drive period, per cycle
        command = next_command(drive.state, target, reset_faults)
        commands += command is not None
        drive.on_controlword((command or HOLD[target]).value)
        drive.tick(stopped=stopped)
        states.append(drive.state)
    # At most 4 commands, and one more cycle where the drive moves on its own (booting, fault reaction).
    assert commands <= 4
    assert states[4] in REST[target, reset_faults]
    assert states[4] is states[5]
    assert next_command(drive.state, target, reset_faults) is None
    if target is OE and (reset_faults or start not in (FRA, FLT)):
        assert drive.state is OE
    if start is OE and target is QSA and not stopped:
        assert drive.state is QSA
    assert drive.state is not OE or target is OE  # torque only when enabling


def test_next_command_rejects_other_targets() -> None:
    with pytest.raises(ProtocolError, match="SWITCHED_ON"):
        next_command(SOD, SO)
