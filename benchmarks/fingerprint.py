"""A fingerprint of the closed loop: `python benchmarks/fingerprint.py`.

Prints SHA-256 prefixes of every tick's torque, enable mask and COM and hand errors over two runs on the
embedded simulation without the bus: 8.5 s on the flat through the enable sequence, a pull on the hand,
goal mode with two goals, new gains, the naive posture law, the force feed-forward off, back to guide
mode, the base disabled, an e-stop and its release; and 9 s on slope8 with a 40 N pull. A refactoring that
keeps the arithmetic prints the same two lines; any change of a torque's last bit changes them.
"""

from __future__ import annotations

import hashlib

import numpy as np

from control_core.core import ControlCore
from control_core.intent import HandMode, IntentBox
from control_core.posture import PostureMode
from control_core.tasks import Gains
from hw_bridge.direct import DirectBackend
from hw_bridge.sim_world import SimWorld
from models.controller_model import build_controller_model


def push(force: list[float]):
    return lambda world, _: world.apply_hand_force(np.array(force))


FLAT = {
    10: dict(upper_body_enabled=True, base_enabled=True),
    3000: push([30.0, 5.0, 0.0]),
    4000: push([0.0, 0.0, 0.0]),
    4500: dict(hand_mode=HandMode.GOAL),
    4600: dict(hand_goal=np.array([0.6, 0.1, 0.9])),
    5200: dict(hand_goal=np.array([0.9, 0.1, 0.9])),
    5300: dict(com_gains=Gains(100.0, 20.0), hand_gains=Gains(300.0, 30.0)),
    5600: dict(posture_mode=PostureMode.NAIVE),
    6000: dict(hand_force_feedforward=False),
    6100: dict(hand_mode=HandMode.GUIDE, hand_goal=None),
    6500: dict(base_enabled=False),
    6800: dict(estop=True),
    7000: dict(estop=False),
    7200: dict(base_enabled=True),
}
SLOPE = {10: dict(upper_body_enabled=True, base_enabled=True), 3000: push([40.0, 0.0, 0.0])}


def fingerprint(cm, scene: str, events: dict, ticks: int) -> str:
    """The hash prefix of a run of `ticks` ticks on `scene`, `events` applied at their ticks."""
    digest = hashlib.sha256()
    world = SimWorld(scene)
    backend, box = DirectBackend(world), IntentBox()
    core = ControlCore(cm, 1e-3, box, world.data.qpos[0:3].copy())
    for k in range(ticks):
        event = events.get(k)
        if callable(event):
            event(world, box)
        elif event is not None:
            box.update(**event)
        command, report = core.tick(backend.read())
        backend.write(command)
        for array in (command.torque, command.enable, report.com_error, report.hand_error):
            digest.update(array.tobytes())
    return digest.hexdigest()[:16]


def main() -> None:
    cm = build_controller_model()
    print("flat, every verb ", fingerprint(cm, "flat", FLAT, 8500))
    print("slope8, a pull   ", fingerprint(cm, "slope8", SLOPE, 9000))


if __name__ == "__main__":
    main()
