"""sim.advance: the trajectory of plain mjx.step calls, with forward quantities at the end."""

from __future__ import annotations

import jax
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjxrobust import sim

# A box falling onto a floor beside a damped hinge pendulum: contacts, a constraint
# solve and a kinematic chain, small enough to compile in seconds.
XML = """
<mujoco>
  <option timestep="0.002" integrator="{integrator}"/>
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.1"/>
    <body name="box" pos="0 0 0.05">
      <freejoint/>
      <geom type="box" size="0.02 0.02 0.02" mass="0.1"/>
    </body>
    <body name="arm" pos="0.3 0 0.5">
      <joint name="hinge" type="hinge" axis="0 1 0" damping="0.01"/>
      <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.01"/>
      <site name="tip" pos="0.2 0 0"/>
    </body>
  </worldbody>
</mujoco>
"""


def test_advance_follows_mjx_step_and_leaves_poses_at_the_final_state():
    """With the integrator every env here uses (one compile costs ~20 s on 2 cores)."""
    mj = mujoco.MjModel.from_xml_string(XML.format(integrator="implicitfast"))
    m = mjx.put_model(mj)
    d0 = mjx.make_data(m)
    n = 6

    @jax.jit
    def plain(d):
        return jax.lax.scan(lambda x, _: (mjx.step(m, x), None), d, None, length=n)[0]

    ours = jax.jit(lambda d: sim.advance(m, d, n))(d0)
    ref = plain(d0)
    for name in ("qpos", "qvel", "time", "qacc_warmstart"):
        np.testing.assert_allclose(getattr(ours, name), getattr(ref, name), atol=1e-6)
    # The returned poses are those of the returned qpos, not of the step before.
    at_end = jax.jit(lambda d: mjx.kinematics(m, d))(ref)
    np.testing.assert_allclose(ours.site_xpos, at_end.site_xpos, atol=1e-6)
    np.testing.assert_allclose(ours.xpos, at_end.xpos, atol=1e-6)
    assert not np.allclose(ref.site_xpos, at_end.site_xpos, atol=1e-6)  # mjx.step's lag
    # MuJoCo's own mj_step, n times, then mj_forward: the same state and tip.
    c = mujoco.MjData(mj)
    mujoco.mj_forward(mj, c)
    for _ in range(n):
        mujoco.mj_step(mj, c)
    mujoco.mj_forward(mj, c)
    np.testing.assert_allclose(ours.qpos, c.qpos, atol=1e-5)
    np.testing.assert_allclose(ours.site_xpos, c.site_xpos, atol=1e-5)


def test_advance_rejects_no_substeps_and_integrators_mjx_lacks():
    mj = mujoco.MjModel.from_xml_string(XML.format(integrator="Euler"))
    m = mjx.put_model(mj)
    assert sim.integrator(m) is mjx.euler
    with pytest.raises(ValueError, match="n_substeps"):
        sim.advance(m, mjx.make_data(m), 0)
    with pytest.raises(ValueError, match="IMPLICITFAST"):
        sim.integrator(m.replace(opt=m.opt.replace(integrator=mjx.IntegratorType.DISCRETE)))
