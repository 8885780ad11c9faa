"""The operator's web UI: viser, in its own process, over the robot process's status and verbs.

What it draws comes from the status snapshot (shared memory, read at FRAME_HZ): the robot from
the estimated state (on a real bus that is all there is), in simulation the ground truth as a
translucent ghost, the COM's projection and the support triangle coloured by the margin, each
wheel's load, the hand goal and the estimated pull. What it does goes through RobotProcess.call
(the Session's verbs): viser's callbacks run on its thread pool and only forward the operator's
intent; they never compute control.

Every browser gets its own panel (viser's per-client GUI): one of them controls (`Take control`),
the others watch with their controls disabled. STOP works from every browser: a stop anyone can
press is what an operator expects of a pendant. It is a software stop, not a safety function.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import hmac
import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import viser
import viser.uplot

import models
from control_core.core import Stage
from control_core.intent import FIELDS
from control_core.tuning import Tuning, load_tuning
from hw_bridge.cia402 import State
from models.controller_model import build_controller_model
from models.joints import ACTUATED_JOINTS, ARM, BASE, TORSO
from models.state_conversion import StateMap
from workstation.errors import WorkstationError
from workstation.grip import DEAD_MAN_S
from workstation.robot_process import RobotProcess
from workstation.scene_view import SceneView
from workstation.status import Snapshot

log = logging.getLogger(__name__)

ASSETS = Path(__file__).resolve().parent.parent / "web_assets"
FRAME_HZ = 30.0  # poses
PLOT_HZ = 10.0  # plots
TEXT_HZ = 5.0  # status line, tables
INFO_HZ = 2.0  # the robot process's words (link, scene, errors)
PLOT_SECONDS = 10.0
MIN_WHEEL_LOAD_N = 30.0
COM_BAND_M = 5e-3
FORCE_ARROW_M_PER_N = 0.005  # 60 N draws 0.3 m
STAGES = tuple(Stage)
REFUSED = object()  # what OperatorUI.act returns for a refused verb
LINK_CHOICES = ("direct", "sim", "vcan", "real")
SCENARIOS = ("slope-guide", "slope-goal", "stand")
GROUP_SLICES = {"wheels": BASE, "torso": TORSO, "arm": ARM}
HANDLE_SCALE = 0.22
KEEPALIVE_S = 0.05  # a held drag's point is re-sent this often
SYNC_HOLD_S = 1.0  # a control the operator just changed is not overwritten from the status for this long
CAMERA_LOOK_AT = np.array([0.35, 0.0, 0.55])  # from the base origin, m
CAMERA_OFFSET = np.array([0.8, -1.9, 1.0])  # the camera from the base origin: beside, a little ahead, above


class Liveness:
    """Whether a browser answers websocket pings: the browser's own protocol-level pong, which proves the
    page and the network alive even while a held drag sends nothing.

    viser 1.1.1 (pinned) keeps each client's websocket in its server's `_live_connections`; where that is
    not there, ping() returns None and a still drag is ended by the dead man alone.
    """

    def __init__(self, server: viser.ViserServer) -> None:
        self._websock = getattr(server, "_websock_server", None)

    def ping(self, client_id: int) -> concurrent.futures.Future | None:
        """Send a ping; the future completes when the pong comes back (None if it cannot be sent)."""
        websock = self._websock
        loop = getattr(websock, "_background_event_loop", None)
        connection = getattr(websock, "_live_connections", {}).get(client_id)
        if loop is None or connection is None:
            return None

        async def ping() -> None:
            await (await connection.ping())

        return asyncio.run_coroutine_threadsafe(ping(), loop)


class DragWatch:
    """The controlling browser's drag of the grip handle, kept alive while its browser answers pings.

    The robot process ends a grip whose holds stop for DEAD_MAN_S (the UI process gone); this re-sends
    the held point every KEEPALIVE_S while the browser's last pong or drag update is under DEAD_MAN_S
    old, and ends the drag when neither is (the browser closed or the network gone without a close).
    """

    def __init__(self, liveness: Liveness) -> None:
        self.liveness = liveness
        self.point: list[float] | None = None  # the handle while dragged
        self.last_update = 0.0  # monotonic, s: the browser's last drag update
        self.last_pong = 0.0
        self._ping: concurrent.futures.Future | None = None
        self._ping_sent = 0.0

    def update(self, point: list[float]) -> None:
        """A drag update from the browser."""
        self.point = point
        self.last_update = time.monotonic()

    def end(self) -> None:
        """The drag ended (released, or by the dead man)."""
        self.point = None

    def alive(self, client_id: int) -> bool:
        """Ping the browser (one ping in flight at a time); whether it answered within DEAD_MAN_S."""
        now = time.monotonic()
        if self._ping is not None and self._ping.done():
            if not self._ping.cancelled() and self._ping.exception() is None:
                self.last_pong = self._ping_sent
            self._ping = None
        if self._ping is None:
            self._ping_sent, self._ping = now, self.liveness.ping(client_id)
        return now - max(self.last_pong, self.last_update) <= DEAD_MAN_S


def _colour(margin_m: float) -> tuple[int, int, int]:
    """Support margin (m, the COM's distance inside the triangle) to green / amber / red."""
    if margin_m > 0.05:
        return (40, 170, 80)
    return (235, 160, 30) if margin_m > 0.02 else (220, 40, 40)


def support_margin(point: np.ndarray, corners: np.ndarray) -> float:
    """Signed distance (m) in the ground plane from point (2,) to the nearest edge of the triangle corners
    (3, 2): positive inside."""
    margins = []
    centroid = corners.mean(axis=0)
    for i in range(3):
        a, b = corners[i], corners[(i + 1) % 3]
        edge = b - a
        normal = np.array([-edge[1], edge[0]]) / max(float(np.linalg.norm(edge)), 1e-9)
        if normal.dot(centroid - a) < 0:
            normal = -normal  # inward
        margins.append(float(normal.dot(point - a)))
    return min(margins)


class PlotHistory:
    """The last PLOT_SECONDS of the plotted signals, sampled at PLOT_HZ (short: each push resends it all)."""

    N = int(PLOT_SECONDS * PLOT_HZ)

    def __init__(self, torque_limits: np.ndarray) -> None:
        self.limits = torque_limits
        self.columns = {
            name: np.full(self.N, np.nan)
            for name in (
                "t",
                "com_x",
                "com_y",
                "hand",
                "load_1",
                "load_2",
                "load_3",
                "wheels",
                "torso",
                "arm",
                "control_us",
                "p99_us",
                "missed",
            )
        }
        self.count = 0

    def add(self, s: Snapshot) -> None:
        """One sample of the snapshot."""
        loads = s.wheel_load_true if s.has_truth else s.wheel_load
        fraction = np.abs(s.tau) / self.limits
        row = {
            "t": s.sim_time,
            "com_x": 1e3 * s.com_error[0],
            "com_y": 1e3 * s.com_error[1],
            "hand": 1e2 * float(np.linalg.norm(s.hand_error)),
            "load_1": loads[0],
            "load_2": loads[1],
            "load_3": loads[2],
            "control_us": 1e6 * s.control_median,
            "p99_us": 1e6 * s.control_p99,
            "missed": s.miss_recent,
        }
        for group, part in GROUP_SLICES.items():
            row[group] = float(fraction[part].max())
        for name, column in self.columns.items():
            column[:-1] = column[1:]
            column[-1] = row[name]
        self.count += 1

    def data(self, *names: str) -> tuple[np.ndarray, ...]:
        """(t, *columns) over the samples so far."""
        n = min(self.count, self.N)
        n = max(n, 2)
        return tuple(self.columns[k][-n:].copy() for k in ("t", *names))


@dataclass(frozen=True)
class PlotSpec:
    """A live plot: title, its columns with labels and colours, constant reference lines."""

    title: str
    columns: tuple[tuple[str, str, str], ...]  # (column, label, colour)
    lines: tuple[tuple[float, str], ...] = ()  # (value, label)


PLOTS = (
    PlotSpec("COM error (mm)", (("com_x", "x", "#1f77b4"), ("com_y", "y", "#ff7f0e")), ((5.0, "+5"), (-5.0, "-5"))),
    PlotSpec("hand error (cm)", (("hand", "|e|", "#2ca02c"),)),
    PlotSpec(
        "wheel loads (N)",
        (("load_1", "wheel 1", "#1f77b4"), ("load_2", "wheel 2", "#ff7f0e"), ("load_3", "wheel 3", "#2ca02c")),
        ((MIN_WHEEL_LOAD_N, "30 N"),),
    ),
    PlotSpec(
        "torque / limit",
        (("wheels", "wheels", "#1f77b4"), ("torso", "torso", "#ff7f0e"), ("arm", "arm", "#9467bd")),
    ),
    PlotSpec(
        "control (us) and missed (%)",
        (("control_us", "median", "#1f77b4"), ("p99_us", "p99", "#d62728"), ("missed", "missed %", "#7f7f7f")),
    ),
)


class RobotView:
    """What every browser sees in 3D: the robot, the ghost, the support, the wheel loads, goal and pull."""

    def __init__(self, server: viser.ViserServer, scene: str) -> None:
        self.server = server
        self.cm = build_controller_model()
        self.model = mujoco.MjModel.from_xml_path(str(models.scene_path(scene)))
        self.map = StateMap(self.model, self.cm.model)
        self._qpos = self.model.qpos0.copy()  # the estimate's qpos: the rollers stay at zero
        s = server.scene
        self.robot = SceneView(s, self.model, "/robot")
        self.ghost = SceneView(s, self.model, "/truth", opacity=0.35, include_static=False)
        self.ghost.visible = False
        self.support = s.add_line_segments("/overlay/support", np.zeros((3, 2, 3)), (40, 170, 80), thickness=0.012)
        self.com = s.add_icosphere("/overlay/com", radius=0.03, color=(20, 20, 20))
        self.wheels = [s.add_icosphere(f"/overlay/wheel_{i + 1}", radius=0.025, color=(40, 170, 80)) for i in range(3)]
        self.labels = [s.add_label(f"/overlay/load_{i + 1}", "") for i in range(3)]
        self.goal = s.add_icosphere("/overlay/hand_goal", radius=0.025, color=(30, 90, 220), opacity=0.8)
        self.pull = s.add_line_segments("/overlay/pull", np.zeros((1, 2, 3)), (240, 120, 0), thickness=0.015)
        self._loads = np.zeros(3)

    def update(self, s: Snapshot) -> None:
        """Pose everything from one snapshot (the caller wraps it in server.atomic())."""
        self.map.q_to_mj(s.q, self._qpos)
        self.robot.update(self._qpos)
        if s.has_truth and self.ghost.visible:
            self.ghost.update(s.qpos_true)
        contacts = s.contacts.reshape(3, 3)
        com = s.com
        # The COM projected along the vertical onto the plane through the contacts.
        normal = np.cross(contacts[1] - contacts[0], contacts[2] - contacts[0])
        height = contacts[0][2] - (normal[0] * (com[0] - contacts[0][0]) + normal[1] * (com[1] - contacts[0][1])) / (
            normal[2] if abs(normal[2]) > 1e-9 else 1e-9
        )
        ground = np.array([com[0], com[1], height])
        margin = support_margin(com[:2], contacts[:, :2])
        lift = np.array([0.0, 0.0, 0.005])
        self.support.points = np.stack([contacts + lift, np.roll(contacts, -1, axis=0) + lift], axis=1)
        self.support.colors = np.tile(np.array(_colour(margin), np.uint8), (3, 2, 1))
        self.com.position = ground + lift
        loads = s.wheel_load_true if s.has_truth else s.wheel_load
        for i in range(3):
            self.wheels[i].position = contacts[i] + 2 * lift
            low = not loads[i] >= MIN_WHEEL_LOAD_N
            if low != (not self._loads[i] >= MIN_WHEEL_LOAD_N):
                self.wheels[i].color = (220, 40, 40) if low else (40, 170, 80)
            self.labels[i].position = contacts[i] + np.array([0.0, 0.0, 0.08])
            if abs(loads[i] - self._loads[i]) >= 1.0 or not math.isfinite(loads[i]):
                self.labels[i].text = f"{loads[i]:.0f} N" + (" LOW" if low else "")
        self._loads = np.array(loads)
        self.goal.position = s.hand_goal_world
        hand, force = s.hand, s.grip_force if s.has_truth and s.grip_force.any() else s.hand_force
        self.pull.points = np.array([[hand, hand + FORCE_ARROW_M_PER_N * force]])

    def set_scene(self, scene: str) -> None:
        """Redraw the terrain of another scene."""
        self.robot.remove()
        self.ghost.remove()
        visible = self.ghost.visible
        self.model = mujoco.MjModel.from_xml_path(str(models.scene_path(scene)))
        self.map = StateMap(self.model, self.cm.model)
        self._qpos = self.model.qpos0.copy()
        self.robot = SceneView(self.server.scene, self.model, "/robot")
        self.ghost = SceneView(self.server.scene, self.model, "/truth", opacity=0.35, include_static=False)
        self.ghost.visible = visible


class ClientPanel:
    """One browser's controls, plots and gizmos."""

    def __init__(self, ui: OperatorUI, client: viser.ClientHandle) -> None:
        self.ui, self.client = ui, client
        gui = client.gui
        self.status = gui.add_markdown("connecting...")
        with gui.add_folder("Control"):
            self.who = gui.add_markdown("")
            self.token = gui.add_text("Token", "", visible=ui.token is not None)
            self.take = gui.add_button("Take control")
            self.release = gui.add_button("Release", disabled=True)
            self.stop = gui.add_button("STOP (Space)", color="red", hint="every drive off at once; hotkey Space")
            self.upper = gui.add_checkbox("Enable upper body", False)
            self.base = gui.add_checkbox("Enable base", False)
            self.reset_fault = gui.add_button("Reset fault")
            self.hand_mode = gui.add_dropdown("Hand mode", ("guide", "goal"), initial_value="guide")
            self.posture = gui.add_dropdown("Posture law", ("self-motion", "naive"), initial_value="self-motion")
        with gui.add_folder("View"):
            self.follow = gui.add_checkbox("Follow base", True)
            self.truth = gui.add_checkbox("Show ground truth", False)
            self.reset_view = gui.add_button("Reset view")
        with gui.add_folder("Plots"):
            self.plots = [self._plot(spec) for spec in PLOTS]
        with gui.add_folder("Gains", expand_by_default=False):
            self.sliders = {
                spec.key: gui.add_slider(
                    f"{spec.label} ({spec.unit})",
                    min=spec.low,
                    max=spec.high,
                    step=_step(spec.high),
                    initial_value=spec.default,
                    hint=f"{spec.key}: {spec.low:g} to {spec.high:g} {spec.unit}, default {spec.default:g}",
                )
                for spec in FIELDS
            }
            self.effective = gui.add_markdown("")
            self.entry = gui.add_text("Gain entry", "", hint="type KEY VALUE, e.g. com.kp 150")
            self.apply = gui.add_button("Apply")
            self.defaults = gui.add_button("Defaults")
        with gui.add_folder("Tuning", expand_by_default=False):
            gui.add_markdown(_tuning_text(ui.tuning))
        with gui.add_folder("Link", expand_by_default=False):
            self.link = gui.add_dropdown("Link", LINK_CHOICES, initial_value="direct")
            self.topology_file = gui.add_text("Topology file", "", hint="a topology TOML (instead of the Link choice)")
            self.switch = gui.add_button("Switch")
            self.record = gui.add_button("Record")
            self.drives = gui.add_markdown("")
        self.sim_folder = gui.add_folder("Simulation", expand_by_default=False)
        with self.sim_folder:
            self.scene = gui.add_dropdown("Scene", models.SCENE_NAMES, initial_value=ui.scene)
            self.reset_robot = gui.add_button("Reset robot")
            self.scenario = gui.add_dropdown("Scenario", SCENARIOS, initial_value="slope-guide")
            self.run = gui.add_button("Run")
            self.scenario_text = gui.add_markdown("")
        with gui.add_folder("Help", expand_by_default=False):
            gui.add_markdown(_help_text())
        self.controls = [
            self.release,
            self.upper,
            self.base,
            self.reset_fault,
            self.hand_mode,
            self.posture,
            *self.sliders.values(),
            self.entry,
            self.apply,
            self.defaults,
            self.link,
            self.topology_file,
            self.switch,
            self.record,
            self.scene,
            self.reset_robot,
            self.scenario,
            self.run,
        ]
        self.grip: viser.TransformControlsHandle | None = None
        self.goal: viser.TransformControlsHandle | None = None
        self.dragging = False
        self.drag = DragWatch(ui.liveness)
        self._last_base: np.ndarray | None = None
        self._downloads: tuple[str, list] = ("", [])  # the output folder offered, and its buttons
        self._touched: dict[int, float] = {}  # id(handle) -> when the operator last changed it (monotonic)
        self._wire()
        self.set_controlling(False)

    # -- building ----------------------------------------------------------------------------------
    def _plot(self, spec: PlotSpec) -> viser.GuiUplotHandle:
        series = [viser.uplot.Series(label="t (s)")]
        for _, label, colour in spec.columns:
            series.append(viser.uplot.Series(label=label, stroke=colour, width=1.5))
        for _, label in spec.lines:
            series.append(viser.uplot.Series(label=label, stroke="#aaaaaa", width=1, dash=[4, 4]))
        return self.client.gui.add_uplot(
            data=self._plot_data(spec),
            series=tuple(series),
            title=spec.title,
            scales={"x": viser.uplot.Scale(time=False, auto=True)},
            aspect=2.0,
        )

    def _plot_data(self, spec: PlotSpec) -> tuple[np.ndarray, ...]:
        data = self.ui.history.data(*(c for c, _, _ in spec.columns))
        return data + tuple(np.full(len(data[0]), value) for value, _ in spec.lines)

    def _wire(self) -> None:
        ui = self.ui
        act = self._act
        self.take.on_click(lambda e: ui.take_control(self, self.token.value))
        self.release.on_click(lambda e: ui.release_control(self))
        self.stop.on_click(lambda e: ui.stop_all(self))
        self.client.gui.add_command("STOP", hotkey="space", description="every drive off").on_trigger(
            lambda e: ui.stop_all(self)
        )
        self.upper.on_update(lambda e: self._from_user(e) and act("arm", group="upper body", on=self.upper.value))
        self.base.on_update(lambda e: self._from_user(e) and act("arm", group="base", on=self.base.value))
        self.reset_fault.on_click(lambda e: act("reset_fault"))
        self.hand_mode.on_update(lambda e: self._from_user(e) and self._set_hand_mode())
        self.posture.on_update(
            lambda e: self._from_user(e) and act("set_posture_mode", mode=self.posture.value.replace("-", "_"))
        )
        self.truth.on_update(lambda e: ui.show_truth(self.truth.value))
        self.reset_view.on_click(lambda e: self.reset_camera())
        for key, slider in self.sliders.items():
            slider.on_update(lambda e, k=key: self._from_user(e) and act("set_values", values={k: e.target.value}))
        self.apply.on_click(lambda e: self._apply_entry())
        self.defaults.on_click(lambda e: act("set_defaults") and self._show_defaults())
        self.switch.on_click(lambda e: self._confirm_switch())
        self.record.on_click(lambda e: self._record())
        self.scene.on_update(lambda e: self._from_user(e) and ui.set_scene(self, self.scene.value))
        self.reset_robot.on_click(lambda e: act("reset_robot"))
        self.run.on_click(lambda e: ui.run_scenario(self, self.scenario.value))

    def _from_user(self, event: viser.GuiEvent) -> bool:
        # Assigning a value from Python fires on_update with client_id None: only a browser's change acts.
        if event.client_id is None:
            return False
        self._touched[id(event.target)] = time.monotonic()
        return True

    def _sync(self, handle, value) -> None:
        """Show the robot's value in a control, unless the operator changed it within SYNC_HOLD_S (the status
        may not show the change yet, and the change's callback reads the control's value)."""
        if handle.value != value and time.monotonic() - self._touched.get(id(handle), -math.inf) > SYNC_HOLD_S:
            handle.value = value

    def _act(self, verb: str, **kwargs) -> bool:
        return self.ui.act(self, verb, **kwargs) is not REFUSED

    # -- controlling or watching -------------------------------------------------------------------
    def set_controlling(self, on: bool) -> None:
        """Enable this browser's controls (it controls) or disable them (it watches)."""
        for handle in self.controls:
            handle.disabled = not on
        self.take.disabled = on
        self.release.disabled = not on
        self._sync_gizmos(on)

    def notify(self, title: str, body: str, error: bool = True) -> None:
        """A notification in this browser."""
        self.client.add_notification(title, body, color="red" if error else "blue", auto_close_seconds=8.0)

    def _sync_gizmos(self, controlling: bool) -> None:
        """The controlling browser's gizmo: the grip handle (guide mode, simulation) or the goal (goal mode)."""
        ui = self.ui
        want_grip = controlling and ui.mode == "guide" and ui.simulated
        want_goal = controlling and ui.mode == "goal"
        if want_grip and self.grip is None:
            self.grip = self.client.scene.add_transform_controls(
                "/grip", scale=HANDLE_SCALE, disable_rotations=True, depth_test=False, line_width=4.0
            )
            self.grip.on_update(self._on_grip)
        elif not want_grip and self.grip is not None:
            self.grip.remove()
            self.grip = None
        if want_goal and self.goal is None:
            snap = ui.snapshot
            start = snap.hand if snap is not None else np.zeros(3)
            self.goal = self.client.scene.add_transform_controls(
                "/goal", scale=HANDLE_SCALE, disable_rotations=True, depth_test=False, position=tuple(start)
            )
            self.goal.on_update(self._on_goal)
        elif not want_goal and self.goal is not None:
            self.goal.remove()
            self.goal = None

    def _on_grip(self, event: viser.TransformControlsEvent) -> None:
        if event.phase == "end":
            self.dragging = False
            self.drag.end()
            self.ui.act(self, "release_grip")
            return
        point = [float(x) for x in event.target.position]
        self.dragging = True
        self.drag.update(point)
        if self.ui.act(self, "hold_grip", point=point) is REFUSED:
            self.dragging = False
            self.drag.end()

    def _on_goal(self, event: viser.TransformControlsEvent) -> None:
        self.dragging = event.phase != "end"
        self._act("set_hand_goal", goal=[float(x) for x in event.target.position])

    def _set_hand_mode(self) -> None:
        if self._act("set_hand_mode", mode=self.hand_mode.value):
            self.ui.mode_changed(self.hand_mode.value)

    def _apply_entry(self) -> None:
        text = self.entry.value.replace("=", " ").split()
        if len(text) != 2:
            self.notify("Refused", f"gain entry {self.entry.value!r}: expected KEY VALUE, e.g. com.kp 150")
            return
        key, value = text
        try:
            number = float(value)
        except ValueError:
            self.notify("Refused", f"{key} = {value!r}: expected a number")
            return
        if self._act("set_values", values={key: number}):
            self.entry.value = ""

    def _show_defaults(self) -> bool:
        for spec in FIELDS:
            self.sliders[spec.key].value = spec.default
        return True

    def _record(self) -> None:
        on = self.record.label == "Record"
        path = self.ui.act(self, "record", on=on)
        if path is REFUSED:
            return
        self.record.label = "Stop recording" if on else "Record"
        if path:
            self.notify("Recording" if on else "Recorded", f"bus traffic (candump): {path}", error=False)

    def _confirm_switch(self) -> None:
        if not self.ui.controls(self):
            self.notify("Watching", "Take control first")
            return
        choice = self.topology_file.value.strip() or self.link.value
        with self.client.gui.add_modal(f"Switch link to {choice}?") as modal:
            self.client.gui.add_markdown(
                "Switching disables every drive, closes the current link and opens the new one. "
                "The robot stays disabled until you enable it again."
            )
            typed = None
            if choice == "real":
                typed = self.client.gui.add_text("Type REAL to drive the real robot", "")
            confirm = self.client.gui.add_button("Confirm switch", color="red" if choice == "real" else None)
            cancel = self.client.gui.add_button("Cancel")

            def on_confirm(_e) -> None:
                if typed is not None and typed.value != "REAL":
                    self.notify("Not switched", "type REAL to switch to the real robot")
                    return
                modal.close()
                self.ui.switch_link(self, choice)

            confirm.on_click(on_confirm)
            cancel.on_click(lambda _e: modal.close())

    # -- per frame ---------------------------------------------------------------------------------
    def reset_camera(self) -> None:
        """The camera beside the robot (CAMERA_OFFSET), looking at its torso."""
        snap = self.ui.snapshot
        base = np.zeros(3) if snap is None else snap.q[0:3]
        camera = self.client.camera
        camera.look_at = tuple(base + CAMERA_LOOK_AT)
        camera.position = tuple(base + CAMERA_OFFSET)
        self._last_base = base.copy()

    def update_frame(self, s: Snapshot) -> None:
        """Follow the base with the camera, and put the idle gizmo at the hand."""
        base = s.q[0:3]
        if self._last_base is None:
            self._last_base = base.copy()  # the browser starts at server.initial_camera
        elif self.follow.value:
            shift = base - self._last_base
            if float(np.abs(shift).max()) > 1e-3:
                camera = self.client.camera
                camera.look_at = tuple(np.asarray(camera.look_at) + shift)
                camera.position = tuple(np.asarray(camera.position) + shift)
                self._last_base = base.copy()
        else:
            self._last_base = base.copy()
        if self.grip is not None and not self.dragging:
            self.grip.position = tuple(s.hand)

    def update_plots(self) -> None:
        """Push the plots' last PLOT_SECONDS."""
        for plot, spec in zip(self.plots, PLOTS, strict=True):
            plot.data = self._plot_data(spec)

    def update_text(self, s: Snapshot, info: dict) -> None:
        """Status line, who controls, effective gains, drive table, enable flags."""
        faults = [f"{n} {_fault_text(c)}" for n, c in zip(ACTUATED_JOINTS, s.drive_fault, strict=True) if c]
        stage = STAGES[int(s.stage)].value if s.link_open else "no link: every drive disabled"
        error = info.get("error", "")
        line = (
            f"**t** {s.sim_time:7.2f} s &nbsp; **RT** {s.realtime_factor:.2f} &nbsp; **loop** {s.loop_rate:.0f} Hz"
            f" &nbsp; **missed** {s.miss_recent:.2f} % &nbsp; **link** {info.get('link', '?')}"
            f" &nbsp; **{stage}**{' (parked)' if s.parked else ''}{' **STOP**' if s.estop else ''}"
            f"<br/>faults: {', '.join(faults) if faults else 'none'}{f' | {error}' if error else ''}"
        )
        self.status.content = line
        ui = self.ui
        mine = ui.controller is self
        holder = "you" if mine else ("nobody" if ui.controller is None else f"browser {ui.controller.client.client_id}")
        self.who.content = f"controlled by **{holder}**"
        rows = ["| gain | set | effective |", "|---|---|---|"]
        for spec in FIELDS:
            rows.append(f"| {spec.key} | {ui.intent_value(spec.key):g} | {s.gain(spec.key):.3g} |")
        self.effective.content = "\n".join(rows)
        drive_rows = ["| drive | CiA 402 state | fault |", "|---|---|---|"]
        for name, state, fault in zip(ACTUATED_JOINTS, s.drive_state, s.drive_fault, strict=True):
            label = State(int(state)).name.replace("_", " ").lower() if state >= 1 else "-"
            drive_rows.append(f"| {name} | {label} | {_fault_text(fault)} |")
        self.drives.content = "\n".join(drive_rows)
        self._sync(self.upper, bool(s.upper_body_enabled))
        self._sync(self.base, bool(s.base_enabled))
        self._sync(self.hand_mode, "goal" if s.hand_mode else "guide")
        scenario = info.get("scenario", {"text": "", "output_dir": ""})
        if self.scenario_text.content != scenario["text"]:
            self.scenario_text.content = scenario["text"]
        self._offer_downloads(scenario["output_dir"])

    def _offer_downloads(self, folder: str) -> None:
        """Buttons to download a finished live scenario's metrics.json and report.png."""
        if folder == self._downloads[0]:
            return
        for button in self._downloads[1]:
            button.remove()
        buttons = []
        if folder:
            with self.sim_folder:
                for name in ("metrics.json", "report.png"):
                    button = self.client.gui.add_button(f"Download {name}")
                    button.on_click(lambda _e, n=name: self._download(Path(folder) / n))
                    buttons.append(button)
        self._downloads = (folder, buttons)

    def _download(self, path: Path) -> None:
        try:
            self.client.send_file_download(path.name, path.read_bytes())
        except OSError as exc:
            self.notify("Download failed", f"{path}: {exc.strerror}")


def _fault_text(code: float) -> str:
    if code == 0:
        return "-"
    return "feedback lost" if code < 0 else f"0x{int(code):04X}"


def _step(high: float) -> float:
    return 10 ** math.floor(math.log10(high / 200.0)) if high > 0 else 0.01


def _tuning_text(tuning: Tuning) -> str:
    """The control core's settings as a table (read-only: they are set by --tuning FILE at start)."""
    rows = [f"From `{Path(tuning.source).name}`; set with `--tuning FILE` at start.", "", "| setting | value | range |"]
    rows.append("| --- | --- | --- |")
    for e in tuning.entries:
        value = ", ".join(f"{v:g}" for v in e.value) if isinstance(e.value, tuple) else f"{e.value:g}"
        rows.append(f"| {e.section}.{e.key} | {value} {e.unit} | {e.low:g} to {e.high:g} |")
    return "\n".join(rows)


def _help_text() -> str:
    path = ASSETS / "help.md"
    return path.read_text() if path.exists() else "web_assets/help.md is missing"


class OperatorUI:
    """The viser server, its browsers, and the one that controls."""

    def __init__(
        self,
        robot: RobotProcess,
        server: viser.ViserServer,
        scene: str,
        token: str | None = None,
        tuning: Tuning | None = None,
    ) -> None:
        self.robot, self.server, self.scene, self.token = robot, server, scene, token
        self.tuning = load_tuning() if tuning is None else tuning  # the robot process's, shown read-only
        info = robot.first_info
        self.info: dict = _info_dict(info)
        self.simulated = info.simulated
        self.mode = "guide"
        self.controller: ClientPanel | None = None
        self.panels: dict[int, ClientPanel] = {}
        self.snapshot: Snapshot | None = None
        self._intent: dict[str, float] = {spec.key: spec.default for spec in FIELDS}
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self.liveness = Liveness(server)
        _theme(server)
        server.scene.set_up_direction("+z")
        # No shadow maps: the browser usually renders in software on the robot's own machine (loopback), where
        # every millisecond of its rendering is taken from the control loop's cores.
        server.scene.configure_default_lights(cast_shadow=False)
        server.initial_camera.look_at = tuple(CAMERA_LOOK_AT)
        server.initial_camera.position = tuple(CAMERA_OFFSET)
        self.view = RobotView(server, scene)
        self.history = PlotHistory(self.view.cm.torque_limits)
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)
        self._threads = [
            threading.Thread(target=self._frames, name="ui-frames", daemon=True),
            threading.Thread(target=self._keepalive, name="ui-drag-keepalive", daemon=True),
        ]
        for thread in self._threads:
            thread.start()

    # -- browsers ----------------------------------------------------------------------------------
    def _connect(self, client: viser.ClientHandle) -> None:
        panel = ClientPanel(self, client)
        with self._lock:
            self.panels[client.client_id] = panel

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            panel = self.panels.pop(client.client_id, None)
            if panel is not None and panel is self.controller:
                # The controlling browser is gone: the pull ends (as the dead man would), control is free.
                self.controller = None
                panel.drag.end()
                with contextlib.suppress(WorkstationError):
                    self.robot.call("release_grip")
                log.info("controlling browser %d left: grip released, control free", client.client_id)

    def controls(self, panel: ClientPanel) -> bool:
        """Whether this browser is the controlling one."""
        return self.controller is panel

    def take_control(self, panel: ClientPanel, token: str) -> None:
        """Give control to a browser (with the token, if the server has one), if nobody else has it."""
        with self._lock:
            if self.controller is panel:
                return
            if self.controller is not None:
                panel.notify("Refused", f"browser {self.controller.client.client_id} controls; it must Release first")
                return
            if self.token is not None and not hmac.compare_digest(token.encode(), self.token.encode()):
                panel.notify("Refused", "wrong token: taking control needs the token serve was started with")
                return
            self.controller = panel
            panel.set_controlling(True)
            panel.notify("Control", "you control the robot; Release when done", error=False)

    def release_control(self, panel: ClientPanel) -> None:
        """A browser gives control back."""
        with self._lock:
            if self.controller is not panel:
                return
            self.controller = None
            panel.drag.end()
            with contextlib.suppress(WorkstationError):
                self.robot.call("release_grip")
            panel.set_controlling(False)

    def act(self, panel: ClientPanel, verb: str, **kwargs) -> object:
        """Run a verb for a browser if it controls: its value, or REFUSED (shown in that browser's
        notifications, with the reason)."""
        if self.controller is not panel:
            panel.notify("Watching", "another browser controls (or nobody): Take control first")
            return REFUSED
        try:
            value = self.robot.call(verb, **kwargs)
        except WorkstationError as exc:
            panel.notify("Refused", str(exc))
            return REFUSED
        if verb == "set_values":
            self._intent.update(kwargs["values"])
        elif verb == "set_defaults":
            self._intent = {spec.key: spec.default for spec in FIELDS}
        return value

    def intent_value(self, key: str) -> float:
        """The operator's setting of a tunable, as last accepted."""
        return self._intent[key]

    def stop_all(self, panel: ClientPanel) -> None:
        """STOP from any browser: the robot process's stop counter first (no lock, no pipe), then the verb,
        which stamps who stopped and reports a robot process that is gone."""
        self.robot.stop_now()
        with self._lock:
            for p in list(self.panels.values()):
                p.dragging = False
                p.drag.end()
        try:
            self.robot.call("stop_all", client=f"browser {panel.client.client_id}")
        except WorkstationError as exc:
            panel.notify("STOP failed", str(exc))
            return

    def mode_changed(self, mode: str) -> None:
        """The hand mode changed: the controlling browser's gizmo changes with it."""
        self.mode = mode
        if self.controller is not None:
            self.controller._sync_gizmos(True)

    def show_truth(self, on: bool) -> None:
        """Show or hide the ground-truth ghost (simulation only)."""
        self.view.ghost.visible = on and self.simulated

    def switch_link(self, panel: ClientPanel, choice: str) -> None:
        """Switch the link; a failure is shown in words and the robot stays disabled on no link."""
        panel.notify("Switching", f"to {choice}...", error=False)
        if self.act(panel, "switch_link", choice=choice) is not REFUSED:
            panel.notify("Link", f"now on {choice}", error=False)
        self._poll_info()
        if self.controller is not None:
            self.controller._sync_gizmos(True)

    def set_scene(self, panel: ClientPanel, scene: str) -> None:
        """Simulation only: another scene, the robot at its start."""
        if self.act(panel, "set_scene", scene=scene) is not REFUSED:
            with self.server.atomic():
                self.view.set_scene(scene)
            self.scene = scene

    def run_scenario(self, panel: ClientPanel, name: str) -> None:
        """Run a scenario live."""
        if self.act(panel, "run_scenario", name=name) is not REFUSED:
            panel.notify("Scenario", f"{name} running; drag the handle to take over, STOP to end", error=False)

    # -- the frame loop ----------------------------------------------------------------------------
    def _frames(self) -> None:
        period = 1.0 / FRAME_HZ
        frame = 0
        next_info = 0.0
        while not self._stop.is_set():
            start = time.monotonic()
            try:
                self._frame(frame, start >= next_info)
            except Exception:  # a failure to draw must not end the UI; it is logged, the next frame retries
                log.exception("frame %d", frame)
            if start >= next_info:
                next_info = start + 1.0 / INFO_HZ
            frame += 1
            self._stop.wait(max(0.0, period - (time.monotonic() - start)))

    def _frame(self, frame: int, poll: bool) -> None:
        if poll:
            self._poll_info()
        s = self.robot.status.read()
        if s is None:
            return
        self.snapshot = s
        with self.server.atomic():
            self.view.update(s)
            for panel in list(self.panels.values()):
                panel.update_frame(s)
        every = round(FRAME_HZ / PLOT_HZ)
        if frame % every == 0:
            self.history.add(s)
            for panel in list(self.panels.values()):
                panel.update_plots()
        if frame % round(FRAME_HZ / TEXT_HZ) == 0:
            for panel in list(self.panels.values()):
                panel.update_text(s, self.info)

    def _keepalive(self) -> None:
        """Keep the controlling browser's held drag alive while it answers pings; end it when it does not."""
        while not self._stop.wait(KEEPALIVE_S):
            panel = self.controller
            if panel is None or panel.drag.point is None:
                continue
            with self._lock:  # against a disconnect or STOP ending the drag between the check and the call
                point = panel.drag.point
                if point is None or panel is not self.controller:
                    continue
                if panel.drag.alive(panel.client.client_id):
                    with contextlib.suppress(WorkstationError):
                        self.robot.call("hold_grip", point=point)
                    continue
                panel.drag.end()
            panel.dragging = False
            with contextlib.suppress(WorkstationError):
                self.robot.call("release_grip")
            log.info("browser %d stopped answering during a drag: grip released", panel.client.client_id)

    def _poll_info(self) -> None:
        try:
            info = self.robot.call("info")
        except WorkstationError as exc:
            self.info = {**self.info, "error": str(exc)}
            return
        self.info = _info_dict(info)
        simulated = info.simulated
        if simulated != self.simulated:
            self.simulated = simulated
            if not simulated:
                self.view.ghost.visible = False
        with contextlib.suppress(WorkstationError):
            self.info["scenario"] = self.robot.call("scenario_state")

    def close(self) -> None:
        """Stop drawing (the server and the robot process are closed by their owners)."""
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=1.0)


def _info_dict(info) -> dict:
    return {"link": info.link, "path": info.path, "error": info.error, "scene": info.scene}


def _theme(server: viser.ViserServer) -> None:
    logo = ASSETS / "logo.svg"
    image = None
    if logo.exists():
        import base64

        url = "data:image/svg+xml;base64," + base64.b64encode(logo.read_bytes()).decode()
        image = viser.theme.TitlebarImage(image_url_light=url, image_url_dark=None, image_alt="Dreamer", href=None)
    server.gui.configure_theme(
        titlebar_content=viser.theme.TitlebarConfig(buttons=(), image=image),
        control_layout="fixed",
        control_width="large",
        show_logo=False,
        show_share_button=False,
        brand_color=(38, 84, 124),
    )
