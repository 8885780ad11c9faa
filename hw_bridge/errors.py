"""The hardware bridge's exceptions, under one root."""

from __future__ import annotations


class BridgeError(Exception):
    """Root of every error raised by `hw_bridge`."""


class TopologyError(BridgeError, ValueError):
    """A topology file or value outside its valid range.

    key: dotted location (e.g. "joints.arm_j3.node_id"); value: what was found (None if
    missing); valid: what would have been accepted.
    """

    def __init__(self, key: str, value: object, valid: str) -> None:
        self.key, self.value, self.valid = key, value, valid
        super().__init__(f"{key} = {value!r}: expected {valid}")


class BusLoadError(TopologyError):
    """A bus whose worst-case cycle does not fit the control period.

    bus: the bus name; load: worst-case cycle time / control period (1.0 = 100 %).
    """

    def __init__(self, bus: str, load: float, cycle_s: float, period_s: float) -> None:
        self.bus, self.load, self.cycle_s, self.period_s = bus, load, cycle_s, period_s
        super().__init__(
            f"buses.{bus}.load",
            f"{100 * load:.1f} %",
            f"<= 100 % (worst-case cycle {1e6 * cycle_s:.0f} us for a {1e6 * period_s:.0f} us period)",
        )


class ProtocolError(BridgeError, ValueError):
    """A frame or object that does not follow the protocol (wrong length, unknown index, bad value).

    what: the frame or object (e.g. "RPDO1 of node 5"); value: what was received; valid: what was expected.
    """

    def __init__(self, what: str, value: object, valid: str) -> None:
        self.what, self.value, self.valid = what, value, valid
        super().__init__(f"{what} = {value!r}: expected {valid}")


class RecordingError(BridgeError):
    """A bus recording that cannot be written. path: the file asked for; reason: why not."""

    def __init__(self, path: object, reason: str) -> None:
        self.path, self.reason = path, reason
        super().__init__(f"recording {path}: cannot write it ({reason})")
