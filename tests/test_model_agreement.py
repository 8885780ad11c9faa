"""MuJoCo (rigid wheels) and Pinocchio agree on the dynamics; the roller model on mass and COM."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

import models

N_STATES = 20
RTOL = 1e-9


def random_state(rng: np.random.Generator, pin_model: pin.Model) -> tuple[np.ndarray, np.ndarray]:
    q = pin.randomConfiguration(pin_model, -np.ones(pin_model.nq), np.ones(pin_model.nq))
    q[3:7] = rng.normal(size=4)
    q[3:7] /= np.linalg.norm(q[3:7])
    return q, rng.normal(size=pin_model.nv)


def relative_error(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-12))


@pytest.fixture(scope="module")
def states(controller_model):
    rng = np.random.default_rng(7)
    return [random_state(rng, controller_model.model) for _ in range(N_STATES)]


def mj_terms(mj_model, smap, q, v):
    """M, b + g and g from MuJoCo, in MuJoCo's velocity coordinates."""
    data = mujoco.MjData(mj_model)
    smap.q_to_mj(q, data.qpos)
    smap.v_to_mj(q, v, data.qvel)
    mujoco.mj_forward(mj_model, data)
    mass = np.zeros((mj_model.nv, mj_model.nv))
    mujoco.mj_fullM(mj_model, data, mass)
    bias = data.qfrc_bias.copy()
    data.qvel[:] = 0
    mujoco.mj_forward(mj_model, data)
    return mass, bias, data.qfrc_bias.copy(), data.subtree_com[mj_model.body("base").id].copy()


def test_mass_gravity_bias_and_com_agree(controller_model, rigid_mj, rigid_map, states):
    pm = controller_model.model
    pd = pm.createData()
    for q, v in states:
        m_mj, bg_mj, g_mj, com_mj = mj_terms(rigid_mj, rigid_map, q, v)
        t = rigid_map.velocity_jacobian(q)
        # v_mj = T v_pin: generalized forces map by T^T, and the derivative of T adds
        # M_mj Tdot v_pin to the bias (Tdot v = [R (w x v_body); 0]).
        t_dot_v = np.zeros(pm.nv)
        t_dot_v[0:3] = t[0:3, 0:3] @ np.cross(v[3:6], v[0:3])
        m_expected = t.T @ m_mj @ t
        g_expected = t.T @ g_mj
        b_expected = t.T @ (bg_mj - g_mj + m_mj @ t_dot_v)

        m_pin = pin.crba(pm, pd, q)
        m_pin = np.triu(m_pin) + np.triu(m_pin, 1).T
        g_pin = pin.computeGeneralizedGravity(pm, pd, q)
        b_pin = pin.nonLinearEffects(pm, pd, q, v) - g_pin
        assert relative_error(m_pin, m_expected) < RTOL
        assert relative_error(g_pin, g_expected) < RTOL
        assert relative_error(b_pin, b_expected) < RTOL
        assert relative_error(pin.centerOfMass(pm, pd, q), com_mj) < RTOL


def test_roller_model_has_the_same_mass_and_com(controller_model, states):
    rollers = mujoco.MjModel.from_xml_path(str(models.robot_path("rollers")))
    from models.state_conversion import StateMap

    smap = StateMap(rollers, controller_model.model)
    pm = controller_model.model
    pd = pm.createData()
    rng = np.random.default_rng(3)
    base = rollers.body("base").id
    assert np.isclose(rollers.body_subtreemass[base], pin.computeTotalMass(pm), rtol=1e-12)
    for q, _ in states:
        data = mujoco.MjData(rollers)
        data.qpos[:] = rng.uniform(-3, 3, size=rollers.nq)  # rollers at arbitrary angles
        smap.q_to_mj(q, data.qpos)
        mujoco.mj_kinematics(rollers, data)
        mujoco.mj_comPos(rollers, data)
        assert relative_error(pin.centerOfMass(pm, pd, q), data.subtree_com[base]) < RTOL
