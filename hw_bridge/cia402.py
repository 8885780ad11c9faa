"""The CiA 402 power state machine, table-driven: statusword and controlword codecs, the drive side
(`DriveStateMachine`, used by the stand-in drives) and the master side (`next_command`).

Numbers follow CiA 402-2 (figure "state machine", table "command coding"); the statusword masks and
controlword values are those of hw_bridge/PROTOCOL.md.
"""

from __future__ import annotations

import enum
from types import MappingProxyType

from hw_bridge.errors import ProtocolError

CYCLIC_SYNCHRONOUS_TORQUE = 10  # 0x6060 modes of operation
# 0x6007 abort connection option codes: what a drive does when it loses its master
ABORT_NO_ACTION, ABORT_FAULT, ABORT_DISABLE_VOLTAGE, ABORT_QUICK_STOP = 0, 1, 2, 3


class State(enum.Enum):
    """A CiA 402 power state. Torque is applied only in OPERATION_ENABLED."""

    NOT_READY_TO_SWITCH_ON = enum.auto()
    SWITCH_ON_DISABLED = enum.auto()
    READY_TO_SWITCH_ON = enum.auto()
    SWITCHED_ON = enum.auto()
    OPERATION_ENABLED = enum.auto()
    QUICK_STOP_ACTIVE = enum.auto()
    FAULT_REACTION_ACTIVE = enum.auto()
    FAULT = enum.auto()


# Statusword bits 0..3, 5, 6 that identify each state: (mask, value). Bit 5 (quick stop, active low) is
# don't-care in the four states with mask 0x4F; it is encoded as 0 there.
STATUS_PATTERNS: MappingProxyType[State, tuple[int, int]] = MappingProxyType(
    {
        State.NOT_READY_TO_SWITCH_ON: (0x4F, 0x00),
        State.SWITCH_ON_DISABLED: (0x4F, 0x40),
        State.READY_TO_SWITCH_ON: (0x6F, 0x21),
        State.SWITCHED_ON: (0x6F, 0x23),
        State.OPERATION_ENABLED: (0x6F, 0x27),
        State.QUICK_STOP_ACTIVE: (0x6F, 0x07),
        State.FAULT_REACTION_ACTIVE: (0x4F, 0x0F),
        State.FAULT: (0x4F, 0x08),
    }
)
SW_VOLTAGE_ENABLED = 1 << 4
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
_STATE_BITS = 0x6F

# Every combination of the state bits, decoded once, so that state_of is one lookup in the 1 kHz path.
_STATE_OF_BITS: dict[int, State] = {
    bits: state
    for bits in range(_STATE_BITS + 1)
    if bits & ~_STATE_BITS == 0
    for state, (mask, value) in STATUS_PATTERNS.items()
    if bits & mask == value
}


def statusword(
    state: State,
    *,
    voltage_enabled: bool = True,
    warning: bool = False,
    remote: bool = True,
    target_reached: bool = False,
) -> int:
    """The statusword (0x6041, u16) a drive in `state` reports, with bits 4, 7, 9 and 10 as given."""
    return (
        STATUS_PATTERNS[state][1]
        | (SW_VOLTAGE_ENABLED if voltage_enabled else 0)
        | (SW_WARNING if warning else 0)
        | (SW_REMOTE if remote else 0)
        | (SW_TARGET_REACHED if target_reached else 0)
    )


def state_of(word: int) -> State:
    """The state a statusword (u16) reports; ProtocolError for a word that matches no state."""
    try:
        return _STATE_OF_BITS[word & _STATE_BITS]
    except KeyError:
        raise ProtocolError("CiA 402 statusword", f"0x{word:04X}", "bits 0-3, 5, 6 of a state in PROTOCOL.md") from None


class Command(enum.Enum):
    """A controlword command; the value is the controlword (0x6040, u16) the master sends.

    DISABLE_OPERATION is an alias of SWITCH_ON: CiA 402 gives both the bit pattern 0x07 and a drive
    tells them apart only by its state (Switched on: no change; Operation enabled: transition 5).
    """

    SHUTDOWN = 0x06
    SWITCH_ON = 0x07
    DISABLE_OPERATION = 0x07
    ENABLE_OPERATION = 0x0F
    DISABLE_VOLTAGE = 0x00
    QUICK_STOP = 0x02
    FAULT_RESET = 0x80


CW_FAULT_RESET = 0x80
_COMMAND_BITS = 0x8F
# CiA 402 command coding over bits 7, 3, 2, 1, 0 as (mask, value): together they cover every combination
# exactly once, so every controlword decodes to one command. Bit 7 set reads as FAULT_RESET whatever
# bits 0..3 say; whether it resets is the drive's business (rising edge, Fault state).
_COMMAND_PATTERNS: tuple[tuple[Command, int, int], ...] = (
    (Command.FAULT_RESET, 0x80, 0x80),
    (Command.DISABLE_VOLTAGE, 0x82, 0x00),  # 0xxx xx0x
    (Command.QUICK_STOP, 0x86, 0x02),  # 0xxx x01x
    (Command.SHUTDOWN, 0x87, 0x06),  # 0xxx x110
    (Command.SWITCH_ON, 0x8F, 0x07),  # 0xxx 0111 (also disable operation)
    (Command.ENABLE_OPERATION, 0x8F, 0x0F),  # 0xxx 1111
)
_COMMAND_OF_BITS: dict[int, Command] = {
    bits: command
    for bits in range(_COMMAND_BITS + 1)
    if bits & ~_COMMAND_BITS == 0
    for command, mask, value in _COMMAND_PATTERNS
    if bits & mask == value
}


def command_of(controlword: int) -> Command:
    """The command a controlword (u16) encodes (bits 0..3 and 7; the others are ignored)."""
    return _COMMAND_OF_BITS[controlword & _COMMAND_BITS]


_S, _C = State, Command
# Drive side: the transitions a controlword triggers (CiA 402 numbering). Pairs not listed leave the
# state unchanged. Quick stop option codes 1..4 (the default, 2, included) leave transition 16 out.
TRANSITIONS: MappingProxyType[tuple[State, Command], State] = MappingProxyType(
    {
        (_S.SWITCH_ON_DISABLED, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 2
        (_S.READY_TO_SWITCH_ON, _C.SWITCH_ON): _S.SWITCHED_ON,  # 3
        (_S.READY_TO_SWITCH_ON, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,  # 3 + 4 ("switch on + enable")
        (_S.SWITCHED_ON, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,  # 4
        (_S.OPERATION_ENABLED, _C.DISABLE_OPERATION): _S.SWITCHED_ON,  # 5
        (_S.SWITCHED_ON, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 6
        (_S.READY_TO_SWITCH_ON, _C.QUICK_STOP): _S.SWITCH_ON_DISABLED,  # 7
        (_S.READY_TO_SWITCH_ON, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 7
        (_S.OPERATION_ENABLED, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 8
        (_S.OPERATION_ENABLED, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 9
        (_S.SWITCHED_ON, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 10
        (_S.SWITCHED_ON, _C.QUICK_STOP): _S.SWITCH_ON_DISABLED,  # 10
        (_S.OPERATION_ENABLED, _C.QUICK_STOP): _S.QUICK_STOP_ACTIVE,  # 11
        (_S.QUICK_STOP_ACTIVE, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 12
        (_S.FAULT, _C.FAULT_RESET): _S.SWITCH_ON_DISABLED,  # 15, on the rising edge of bit 7 only
    }
)
# Quick stop option codes 5..8 stay in Quick stop active once stopped and allow transition 16.
TRANSITIONS_QUICK_STOP_HOLD: MappingProxyType[tuple[State, Command], State] = MappingProxyType(
    {**TRANSITIONS, (_S.QUICK_STOP_ACTIVE, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED}  # 16
)
QUICK_STOP_OPTION_CODES = range(1, 9)  # 0x605A values this drive implements (0, "disable drive", is not)


_STATUSWORDS = {state: statusword(state) for state in State}  # what a drive reports, by state


class DriveStateMachine:
    """The drive side of CiA 402, for one drive; driven by controlwords, faults and `tick()`.

    quick_stop_option_code: 0x605A, 1..4 (default 2) go on to Switch on disabled once stopped, 5..8 stay
    in Quick stop active and can be re-enabled (transition 16).
    """

    __slots__ = ("_bit7", "_state", "_transitions", "quick_stop_option_code")

    def __init__(self, quick_stop_option_code: int = 2) -> None:
        if quick_stop_option_code not in QUICK_STOP_OPTION_CODES:
            raise ProtocolError("0x605A quick stop option code", quick_stop_option_code, "1..8")
        self.quick_stop_option_code = quick_stop_option_code
        self._transitions = TRANSITIONS if quick_stop_option_code <= 4 else TRANSITIONS_QUICK_STOP_HOLD
        self._state = State.NOT_READY_TO_SWITCH_ON  # transition 0: power on, initialising
        self._bit7 = False

    @property
    def state(self) -> State:
        """The current CiA 402 state."""
        return self._state

    @property
    def statusword(self) -> int:
        """0x6041 for the current state (voltage enabled, remote)."""
        return _STATUSWORDS[self._state]

    @property
    def torque_enabled(self) -> bool:
        """True only in Operation enabled: elsewhere the joint is braked or damped."""
        return self._state is State.OPERATION_ENABLED

    def on_controlword(self, controlword: int) -> State:
        """Apply a received controlword (u16); returns the new state."""
        command = _COMMAND_OF_BITS[controlword & _COMMAND_BITS]
        rising = bool(controlword & CW_FAULT_RESET) and not self._bit7
        self._bit7 = bool(controlword & CW_FAULT_RESET)
        if command is not Command.FAULT_RESET or rising:
            self._state = self._transitions.get((self._state, command), self._state)
        return self._state

    def on_fault(self) -> State:
        """A drive fault (transition 13): Fault reaction active, then Fault at the next `tick()`."""
        if self._state is not State.FAULT:
            self._state = State.FAULT_REACTION_ACTIVE
        return self._state

    def quick_stop(self) -> State:
        """The drive's own quick stop, e.g. on loss of the master heartbeat with 0x6007 = 3 (transition 11)."""
        if self._state is State.OPERATION_ENABLED:
            self._state = State.QUICK_STOP_ACTIVE
        return self._state

    def tick(self, *, stopped: bool) -> State:
        """Advance the automatic transitions by one period; `stopped`: the joint is at rest.

        1: initialisation done -> Switch on disabled; 14: fault reaction (torque off, brake) done -> Fault;
        12: quick stop finished -> Switch on disabled (option codes 1..4).
        """
        if self._state is State.NOT_READY_TO_SWITCH_ON:
            self._state = State.SWITCH_ON_DISABLED
        elif self._state is State.FAULT_REACTION_ACTIVE:
            self._state = State.FAULT
        elif self._state is State.QUICK_STOP_ACTIVE and stopped and self.quick_stop_option_code <= 4:
            self._state = State.SWITCH_ON_DISABLED
        return self._state


# Master side: the command that moves a drive one transition toward each target; None where no command
# helps (already there, or the drive moves on its own: booting, fault reaction, quick stop ramp down).
# A QUICK_STOP_ACTIVE target is "stop": every state without torque already satisfies it.
_PLANS: MappingProxyType[State, MappingProxyType[State, Command | None]] = MappingProxyType(
    {
        _S.OPERATION_ENABLED: MappingProxyType(
            {
                _S.NOT_READY_TO_SWITCH_ON: None,
                _S.SWITCH_ON_DISABLED: _C.SHUTDOWN,
                _S.READY_TO_SWITCH_ON: _C.SWITCH_ON,
                _S.SWITCHED_ON: _C.ENABLE_OPERATION,
                _S.OPERATION_ENABLED: None,
                # Re-enabling after a quick stop goes through Switch on disabled: works for every 0x605A.
                _S.QUICK_STOP_ACTIVE: _C.DISABLE_VOLTAGE,
                _S.FAULT_REACTION_ACTIVE: None,
                _S.FAULT: None,
            }
        ),
        _S.SWITCH_ON_DISABLED: MappingProxyType(
            {
                _S.NOT_READY_TO_SWITCH_ON: None,
                _S.SWITCH_ON_DISABLED: None,
                _S.READY_TO_SWITCH_ON: _C.DISABLE_VOLTAGE,
                _S.SWITCHED_ON: _C.DISABLE_VOLTAGE,
                _S.OPERATION_ENABLED: _C.DISABLE_VOLTAGE,
                _S.QUICK_STOP_ACTIVE: _C.DISABLE_VOLTAGE,
                _S.FAULT_REACTION_ACTIVE: None,
                _S.FAULT: None,
            }
        ),
        _S.QUICK_STOP_ACTIVE: MappingProxyType(
            {
                _S.NOT_READY_TO_SWITCH_ON: None,
                _S.SWITCH_ON_DISABLED: None,
                _S.READY_TO_SWITCH_ON: _C.QUICK_STOP,  # 7, to Switch on disabled
                _S.SWITCHED_ON: _C.QUICK_STOP,  # 10, to Switch on disabled
                _S.OPERATION_ENABLED: _C.QUICK_STOP,  # 11
                _S.QUICK_STOP_ACTIVE: None,
                _S.FAULT_REACTION_ACTIVE: None,
                _S.FAULT: None,  # no torque; a stop never resets a fault
            }
        ),
    }
)
# Targets for which the operator's fault reset is carried out.
_RESET_TARGETS = frozenset({State.OPERATION_ENABLED, State.SWITCH_ON_DISABLED})
# The controlword to keep sending once next_command returns None (a drive reads one every cycle).
HOLD: MappingProxyType[State, Command] = MappingProxyType(
    {
        State.OPERATION_ENABLED: Command.ENABLE_OPERATION,
        State.SWITCH_ON_DISABLED: Command.DISABLE_VOLTAGE,
        State.QUICK_STOP_ACTIVE: Command.QUICK_STOP,
    }
)


def next_command(current: State, target: State, reset_faults: bool = False) -> Command | None:
    """The one command to send now to move a drive from `current` toward `target`.

    target: OPERATION_ENABLED (enable), SWITCH_ON_DISABLED (disable) or QUICK_STOP_ACTIVE (stop).
    reset_faults: the operator asked for a fault reset; a Fault is left alone otherwise. Pass it for one
    cycle per request: the reset is the rising edge of bit 7, so the next word (HOLD) must drop the bit.
    None: nothing to send but HOLD[target] (at the target, or waiting for the drive, or a latched fault).
    """
    try:
        plan = _PLANS[target]
    except KeyError:
        raise ProtocolError("CiA 402 target state", target, f"one of {', '.join(s.name for s in _PLANS)}") from None
    if reset_faults and current is State.FAULT and target in _RESET_TARGETS:
        return Command.FAULT_RESET
    return plan[current]
