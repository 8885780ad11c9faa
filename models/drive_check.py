"""Drive the simulation model over a scene with the joint servo and watch its wheels.

A check of the model itself (traction, rollers, terrain), not of the whole-body
controller: the upper body is held by joint PD and the base follows a commanded
twist. Used by the tests, the simulation benchmark and `workstation drive`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import mujoco
import numpy as np

import models
from models.joint_servo import BaseTwist, JointServo
from models.joints import WHEEL_JOINTS
from models.parameters import load_parameters

# Tipping: the base axis leaves the local ground normal by more than this (a
# margin over the slope changes the base rides through at the ramp's edges).
TIP_ANGLE_DEG = 20.0


@dataclass(frozen=True)
class DriveResult:
    """What a drive over a scene showed.

    max_wheel_airtime_s: (3,) s, longest time each wheel had no roller touching the ground.
    max_tilt_deg: deg, largest angle between the base z-axis and the ground normal under it.
    tipped: the chassis touched the ground or the tilt passed TIP_ANGLE_DEG.
    start_x_m, end_x_m: m, base position along world x; sim_time_s, wall_time_s: s.
    """

    scene: str
    speed_mps: float
    max_wheel_airtime_s: np.ndarray
    max_tilt_deg: float
    chassis_contact: bool
    tipped: bool
    start_x_m: float
    end_x_m: float
    end_z_m: float
    sim_time_s: float
    wall_time_s: float
    steps: int

    @property
    def realtime_factor(self) -> float:
        """Simulated time over wall time."""
        return self.sim_time_s / self.wall_time_s


def load(scene: str) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """A scene at its home keyframe."""
    model = mujoco.MjModel.from_xml_path(str(models.scene_path(scene)))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    mujoco.mj_forward(model, data)
    return model, data


def wheel_index_of_geoms(model: mujoco.MjModel) -> np.ndarray:
    """(ngeom,) wheel index 0..2 of each roller geom, -1 for any other geom."""
    out = np.full(model.ngeom, -1)
    for i, joint in enumerate(WHEEL_JOINTS):
        wheel = model.body(f"{joint}_link").id
        out[model.body_parentid[model.geom_bodyid] == wheel] = i
    return out


def drive_over(scene: str, speed: float = 0.3, past_ramp: float = 0.6, max_time: float = 30.0) -> DriveResult:
    """Drive forward at `speed` (m/s) until `past_ramp` m beyond the ramp's top (or the far flat)."""
    model, data = load(scene)
    terrain = models.terrain(scene)
    servo = JointServo(model, data, load_parameters().base.wheel_radius)
    servo.twist = BaseTwist(vx=speed)
    goal_x = (terrain.ramp_end_x if terrain.has_ramp else 0.0) + past_ramp
    wheel_of_geom = wheel_index_of_geoms(model)
    chassis = model.geom("chassis").id
    base = model.body("base").id
    airtime = np.zeros(3)
    max_airtime = np.zeros(3)
    max_tilt, chassis_contact = 0.0, False
    dt = model.opt.timestep
    start_x = float(data.qpos[0])
    steps = 0
    t0 = time.perf_counter()
    while data.qpos[0] < goal_x and data.time < max_time:
        servo.apply(data)
        mujoco.mj_step(model, data)
        steps += 1
        geoms = data.contact.geom[: data.ncon]
        wheels = wheel_of_geom[geoms].max(axis=1)  # a contact pairs a roller with the terrain
        touching = np.zeros(3, bool)
        touching[wheels[wheels >= 0]] = True
        chassis_contact |= bool(np.any(geoms == chassis))
        airtime = np.where(touching, 0.0, airtime + dt)
        np.maximum(max_airtime, airtime, out=max_airtime)
        z_axis = data.xmat[base].reshape(3, 3)[:, 2]
        cos_tilt = float(np.clip(z_axis @ terrain.normal(float(data.qpos[0])), -1.0, 1.0))
        max_tilt = max(max_tilt, float(np.degrees(np.arccos(cos_tilt))))
    wall = time.perf_counter() - t0
    return DriveResult(
        scene=scene,
        speed_mps=speed,
        max_wheel_airtime_s=max_airtime,
        max_tilt_deg=max_tilt,
        chassis_contact=chassis_contact,
        tipped=chassis_contact or max_tilt > TIP_ANGLE_DEG,
        start_x_m=start_x,
        end_x_m=float(data.qpos[0]),
        end_z_m=float(data.qpos[2]),
        sim_time_s=float(data.time),
        wall_time_s=wall,
        steps=steps,
    )
