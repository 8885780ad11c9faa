"""The simulated robot in its own process: `workstation simulate`, started and stopped by the workstation.

A simulated robot is hardware beside the workstation: its drives and physics run in a
process of their own and reach the master only in CAN frames, over the dreamer_unix
channels that process hosts (hw_bridge/unix_can.py), so the two processes use both
cores. What no bus carries crosses in shared memory (hw_bridge/world_box.py): the
ground truth out (the UI's ghost, the true wheel loads, the grip's hand), the force of
the operator's simulated grip and the state to start from in. `RemoteWorld` is that
world as the workstation sees it (a WorldView, as a SimWorld in this process is).

A stand-in a workstation started outlives it by PARENT_GONE_S (its drives meanwhile
quick stop on the lost heartbeat, as real drives would), then stops.
"""

from __future__ import annotations

import logging
import subprocess
import sys
import threading
import time
from collections import deque
from pathlib import Path

import mujoco
import numpy as np

import models
from hw_bridge.sim_world import WorldTruth
from hw_bridge.world_box import PushBox, TruthBox
from workstation.errors import WorkstationError

log = logging.getLogger(__name__)
READY = "stand-in up"  # the line `workstation simulate` prints once it serves
START_TIMEOUT_S = 60.0  # a cold start imports MuJoCo, pinocchio and canopen and compiles the scene
STOP_TIMEOUT_S = 5.0
PARENT_GONE_S = 2.0  # longer than the sim topology's heartbeat consumer time (0.5 s)


class RemoteWorld:
    """The stand-in process's world, seen through its boxes: its scene's model and file, truth() and
    apply_hand_force(), as SimWorld's."""

    def __init__(self, truth: TruthBox, push: PushBox, model: mujoco.MjModel, scene_path: Path) -> None:
        self.model, self.scene_path = model, scene_path
        self._truth_box = truth
        self._push = push
        self._last: WorldTruth | None = None

    def truth(self) -> WorldTruth:
        """The latest truth the stand-in published (the last one read, if a read found none consistent)."""
        truth = self._truth_box.truth()
        if truth is not None:
            self._last = truth
        if self._last is None:
            raise WorkstationError("the simulated robot has published no state yet")
        return self._last

    def hand(self) -> tuple[np.ndarray, np.ndarray]:
        """The hand site's position (3,) m and velocity (3,) m/s as last published, world axes."""
        truth = self.truth()
        return truth.hand_position, truth.hand_velocity

    def apply_hand_force(self, force: np.ndarray) -> None:
        """The force (3,) N on the simulated hand from the stand-in's next period on."""
        self._push.set_hand_force(force)


class SimProcess:
    """`workstation simulate --topology T --scene S` as a child process, with its world's boxes.

    start: the state the robot starts in (a WorldTruth, e.g. where the last link left it), else the
    scene's start with the base at world x = start_x.
    """

    def __init__(self, topology: str, scene: str, start: WorldTruth | None = None, start_x: float = 0.0) -> None:
        self.topology, self.scene, self.start_state, self.start_x = topology, scene, start, start_x
        self.process: subprocess.Popen | None = None
        self.world: RemoteWorld | None = None
        self._boxes: tuple[TruthBox, PushBox] | None = None
        self._output: deque[str] = deque(maxlen=20)
        self._reader: threading.Thread | None = None

    def start(self) -> SimProcess:
        """Start the process and wait until it serves (a WorkstationError with its last output if it does not)."""
        scene_path = models.scene_path(self.scene)
        model = mujoco.MjModel.from_xml_path(str(scene_path))
        truth, push = TruthBox(model.nq, model.nv, create=True), PushBox(model.nq, model.nv, create=True)
        self._boxes = truth, push
        push.set_start(self.start_state)
        command = [sys.executable, "-m", "workstation.cli", "simulate", "--topology", self.topology]
        command += ["--scene", self.scene, "--truth", truth.name, "--push", push.name]
        if self.start_state is None and self.start_x:
            command += ["--start-x", repr(self.start_x)]
        try:
            self.process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            self._wait_ready()
        except BaseException:
            self.stop()
            raise
        self.world = RemoteWorld(truth, push, model, scene_path)
        log.info("stand-in process %d serves %s on scene %s", self.process.pid, self.topology, self.scene)
        return self

    def _wait_ready(self) -> None:
        ready = threading.Event()
        self._reader = threading.Thread(target=self._read_output, args=(ready,), name="sim-process-output", daemon=True)
        self._reader.start()
        deadline = time.monotonic() + START_TIMEOUT_S
        while not ready.wait(0.05):
            if self.process.poll() is not None or time.monotonic() > deadline:
                self._reader.join(1.0)
                why = "exited" if self.process.poll() is not None else f"did not serve within {START_TIMEOUT_S:g} s"
                output = " | ".join(self._output) or "no output"
                raise WorkstationError(f"the simulated robot's process {why}: {output}")

    def _read_output(self, ready: threading.Event) -> None:
        """The child's output: kept for an error message until it serves, then logged line by line."""
        for line in self.process.stdout:
            line = line.rstrip()
            self._output.append(line)
            if ready.is_set():
                log.info("stand-in: %s", line)
            elif line.startswith(READY):
                ready.set()

    @property
    def alive(self) -> bool:
        """Whether the process runs."""
        return self.process is not None and self.process.poll() is None

    def stop(self) -> None:
        """Ask the process to stop (SIGTERM), kill it after STOP_TIMEOUT_S, and free the boxes."""
        if self.process is not None:
            if self.process.poll() is None:
                self.process.terminate()
                try:
                    self.process.wait(STOP_TIMEOUT_S)
                except subprocess.TimeoutExpired:
                    log.warning("stand-in process %d ignored SIGTERM: killed", self.process.pid)
                    self.process.kill()
                    self.process.wait()
            if self._reader is not None:
                self._reader.join(1.0)
            self.process.stdout.close()
        if self._boxes is not None:
            for box in self._boxes:
                box.close()
            self._boxes = None
        self.world = None

    def __enter__(self) -> SimProcess:
        return self.start()

    def __exit__(self, *_exc) -> None:
        self.stop()
