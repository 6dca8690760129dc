"""Basketball in hoop and the grasp phases: success, layouts, geometry, collision pairs,
grasp-lift-hold in MJX, the scripted expert, registration.

One module fixture rolls the expert out for 8 episodes with one jitted vmapped
step and one jitted vmapped expert in a host loop (as ``test_tabletop_box.py``
does); the grasp test reuses the compiled step with a pick-and-hold expert.
Under pytest-xdist the module stays on one worker (``conftest.py`` groups by
module), so the step compiles once.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from tabletop_sim import check_whole_layout, colliding_pairs, expert_rollout, fixtures_off

from envs.tabletop import basketball, robot
from envs.tabletop import expert as tabletop_expert

NUM_EPISODES = 8
STEPS = 150  # the env's default episode
GRASP_STEPS = 90
BALL = slice(robot.NQ, robot.NQ + 3)  # the ball centre in qpos
HOOP = slice(robot.NQ + 7, robot.NQ + 10)  # the hoop's x, y, yaw in qpos


def _rollout(step_b, expert_b, state, keys, steps):
    qpos, width = [], []
    for _ in range(steps):
        state = step_b(state, expert_b(state, keys))
        qpos.append(np.asarray(state.pipeline_state.qpos))
        width.append(np.asarray(state.obs["proprio"][:, 7]))
    return state, np.stack(qpos, axis=1), np.stack(width, axis=1)


@pytest.fixture(scope="module")
def sim():
    return expert_rollout("basketball_in_hoop", basketball.make_expert, NUM_EPISODES, STEPS, seed=7)


def test_success_false_at_reset_true_on_hand_set_state(sim):
    env, task = sim.env, sim.env.task
    assert env.instruction == "put the ball in the hoop"
    assert float(sim.start.metrics["success"].max()) == 0.0
    assert float(sim.start.done.max()) == 0.0
    var = env.default_variation(jax.random.PRNGKey(0))
    hoop = jnp.asarray([0.16, 0.05, 0.3])
    z_ring = task.ring_height
    state_at = jax.jit(env.state_at)  # one compile for the four states, not op by op

    def state(ball):
        return state_at(basketball.BasketballLayout(jnp.asarray(ball, jnp.float32), hoop), var)

    in_net = state([0.16 + 0.02, 0.05, z_ring - 0.04])
    assert float(in_net.metrics["success"]) == 1.0 and float(in_net.reward) == 1.0
    assert float(in_net.done) == 1.0
    # Under the hoop on the table, above the ring, or level with it but outside: not in.
    for ball in (
        [0.16, 0.05, task.ball_radius],
        [0.16, 0.05, z_ring + 0.03],
        [0.16 + task.ring_radius + 0.01, 0.05, z_ring - 0.04],
    ):
        s = state(ball)
        assert float(s.metrics["success"]) == 0.0 and float(s.reward) == 0.0


def test_poses_by_hand():
    task = basketball.BasketballInHoop()
    q = jnp.asarray([0.01, -0.02, 0.025, 1, 0, 0, 0, 0.15, 0.04, 0.2], jnp.float32)
    np.testing.assert_allclose(np.asarray(task.object_pose(q)), [0.01, -0.02, 0.025, 0.0])
    # Ring corners at R = (0.055 + 0.005) / cos(30 deg) = 0.069282 from the axis, the apex
    # D = 0.09 below: a strand's line is sqrt(R^2 + D^2) = 0.113578 long per unit, and
    # the ball (0.025 + strand 0.003) touches all six at depth
    # D - 0.028 * 0.113578 / 0.069282 = 0.09 - 0.045902 = 0.044098 below the ring (0.2 m).
    assert task.rest_depth() == pytest.approx(0.044098, abs=1e-6)
    np.testing.assert_allclose(
        np.asarray(task.target_pose(q)), [0.15, 0.04, 0.2 - 0.044098, 0.2], atol=1e-6
    )
    np.testing.assert_allclose(np.asarray(task.ring_centre(q)), [0.15, 0.04, 0.2], atol=1e-7)


def test_ring_and_net_geometry_in_mujoco(sim):
    """The ring's capsules sit at the ring's apothem from the axis in its plane, the
    strands meet at the apex below the centre, all placed by the hoop's q."""
    env, task = sim.env, sim.env.task
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[: robot.NQ] = env.rest_qpos
    d.qpos[robot.NQ :] = [0.0, 0.0, 0.025, 1, 0, 0, 0, 0.17, -0.06, 0.4]
    mujoco.mj_kinematics(m, d)
    centre = np.array([0.17, -0.06, task.ring_height])
    for name in basketball.RING_GEOMS:
        g = m.geom(name).id
        assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
        offset = d.geom_xpos[g] - centre
        assert offset[2] == pytest.approx(0.0, abs=1e-6)
        assert np.linalg.norm(offset[:2]) == pytest.approx(task.ring_radius + task.tube_radius)
    for name in basketball.NET_GEOMS:
        g = m.geom(name).id
        axis = d.geom_xmat[g].reshape(3, 3)[:, 2]
        ends = d.geom_xpos[g] + np.array([-1, 1])[:, None] * m.geom_size[g, 1] * axis
        apex = ends[np.argmin(ends[:, 2])]
        np.testing.assert_allclose(apex, centre - [0, 0, task.net_depth], atol=1e-6)
    # The backboard stands behind the ring along the hoop's +x (yaw 0.4).
    board = d.geom_xpos[m.geom(basketball.BOARD).id] - centre
    assert board[:2] @ np.array([np.cos(0.4), np.sin(0.4)]) > task.ring_radius
    assert abs(board[:2] @ np.array([-np.sin(0.4), np.cos(0.4)])) < 1e-6
    # No cylinders anywhere: mjx.ray would not see them.
    assert mujoco.mjtGeom.mjGEOM_CYLINDER not in set(m.geom_type)


def test_colliding_pairs(sim):
    m = fixtures_off(sim.env)

    pairs = colliding_pairs(m)
    ball = basketball.BALL
    hoop = set(basketball.RING_GEOMS + basketball.NET_GEOMS)
    with_ball = {p[0] if p[1] == ball else p[1] for p in pairs if ball in p}
    assert with_ball == {"table"} | set(robot.COLLISION_GEOMS) | hoop
    assert len(with_ball) == 1 + 3 + 2 * basketball.RING_SEGMENTS
    # The hoop touches the ball only; the ball pairs are all the task adds to the scene's
    # gripper x table pairs.
    assert all(ball in p for p in pairs if hoop & set(p))
    assert len(pairs) == len(with_ball) + len(robot.COLLISION_GEOMS)
    for name in (basketball.BOARD, basketball.POST):
        g = m.geom(name).id
        assert m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0


def test_whole_layouts_turn_the_fixed_layout(sim):
    # RLBench's placement: ball and ring centre ``spacing`` apart along the base's x, the
    # hoop's yaw the base's, placed and turned as one within +-pi/4; no episode starts
    # solved.
    task = sim.env.task
    assert task.placement == "whole" and task.base_yaw == (-np.pi / 4, np.pi / 4)
    lay = jax.vmap(task.sample_layout)(jax.random.split(jax.random.PRNGKey(3), 512))
    ball, hoop = np.asarray(lay.ball_pos), np.asarray(lay.hoop_pose)
    nan = np.full(len(ball), np.nan)
    world = np.stack([np.stack([ball[:, 0], ball[:, 1], nan], -1), hoop], axis=1)
    half = task.spacing / 2
    # The ball has no yaw: the base's is read off the hoop (the second piece) first.
    check_whole_layout(
        world[:, ::-1],
        np.asarray([[half, 0.0, 0.0], [-half, 0.0, 0.0]]),
        task.base_region_x,
        task.base_region_y,
        task.base_yaw,
    )
    np.testing.assert_allclose(ball[:, 2], task.ball_radius)  # on the table
    succ = jax.vmap(lambda lay: task.success(task.layout_qpos(lay)))(lay)
    assert float(succ.max()) == 0.0


def test_layouts_in_range_and_unsolved(sim):
    task = dataclasses.replace(sim.env.task, placement="independent")  # the earlier sampler
    lay = jax.vmap(task.sample_layout)(jax.random.split(jax.random.PRNGKey(3), 512))
    ball, hoop = np.asarray(lay.ball_pos), np.asarray(lay.hoop_pose)
    for values, (lo, hi) in (
        (ball[:, 0], task.ball_region_x),
        (ball[:, 1], task.ball_region_y),
        (hoop[:, 0], task.hoop_region_x),
        (hoop[:, 1], task.hoop_region_y),
        (hoop[:, 2], (-task.max_yaw, task.max_yaw)),
    ):
        assert values.min() >= lo and values.max() <= hi
        assert np.ptp(values) > 0.8 * (hi - lo)  # actually random over the range
    np.testing.assert_allclose(ball[:, 2], task.ball_radius)  # on the table
    # The ball starts clear of the ring's outer edge.
    gap = np.linalg.norm(ball[:, :2] - hoop[:, :2], axis=1)
    assert gap.min() > task.ring_radius + 2 * task.tube_radius + task.ball_radius
    succ = jax.vmap(lambda lay: task.success(task.layout_qpos(lay)))(lay)
    assert float(succ.max()) == 0.0


@pytest.mark.slow
def test_grasp_lifts_and_holds_the_ball_in_mjx(sim):
    """The grasp phases pick the ball and lift it 15 cm (>= 10 cm), and the closed
    gripper holds it there for over a second of sim time (mjx.step, 8 envs)."""
    env = sim.env
    radius = env.task.ball_radius
    cfg = tabletop_expert.GraspConfig()
    lift_z = 0.15 + radius

    def pick_and_hold(state, key):
        del key
        data = state.pipeline_state
        tcp = data.site_xpos[env.ids.tcp_site]
        width = state.obs["proprio"][7]
        ball = env.task_q(data.qpos)[:3]
        carry = jnp.concatenate([tcp[:2], jnp.asarray([lift_z])])
        way, grip = tabletop_expert.grasp_waypoint(tcp, ball, width, carry, radius, cfg)
        return tabletop_expert.waypoint_action(env, data, way, cfg.gain, grip)

    _, qpos, width = _rollout(
        sim.step_b, jax.jit(jax.vmap(pick_and_hold)), sim.start, sim.keys, GRASP_STEPS
    )
    height = qpos[:, :, BALL][..., 2] - radius  # above the table
    held = (height > 0.1) & (np.abs(width - 2 * radius) < 0.02)
    # At the end every ball is up and has been for the last 20 steps (1 s) at least.
    assert held[:, -20:].all(), height[:, -1]
    assert (height[:, -1] > 0.14).all()
    # It stayed under the TCP (did not slip or swing out between the pads).
    drift = qpos[:, -20:, BALL][..., :2] - qpos[:, -20:-19, BALL][..., :2]
    assert np.abs(drift).max() < 0.005


@pytest.mark.slow
def test_expert_puts_the_ball_in_the_hoop(sim):
    task = sim.env.task
    assert sim.success.max(axis=1).mean() >= 7 / NUM_EPISODES
    q = np.asarray(sim.final.pipeline_state.qpos)
    final = np.asarray(jax.vmap(task.success)(jnp.asarray(q[:, robot.NQ :])))
    assert final.mean() >= 7 / NUM_EPISODES  # and it stays in the net
    # There it rests at the target pose: on the hoop's axis at the net's rest depth.
    target = np.asarray(sim.final.info["target_pose"])[:, :3]
    ball = q[:, BALL]
    ok = final > 0
    np.testing.assert_allclose(ball[ok], target[ok], atol=0.006)
    # The hoop stays (about) where the layout put it.
    drift = q[:, HOOP] - np.asarray(sim.start.pipeline_state.qpos)[:, HOOP]
    assert np.abs(drift).max() < 0.01


def test_bad_task_settings_error():
    bad = {
        "ball_region_x": dict(ball_region_x=(0.05, -0.05)),
        "hoop_region_y": dict(hoop_region_y=(0.1, 0.1)),
        "ball_radius": dict(ball_radius=0.045),  # wider than the open gripper
        "positive": dict(ball_mass=0.0),
        "ring_radius": dict(ring_radius=0.03),  # no play around a 2.5 cm ball
        "net_depth": dict(net_depth=0.04),  # the ball would not sit below the ring
        "apex": dict(ring_height=0.15),  # the net's apex 6 cm above the table
        "gap": dict(hoop_region_x=(0.08, 0.2)),  # a ball could start under the ring
        "max_yaw": dict(max_yaw=1.5),
    }
    for match, kwargs in bad.items():
        with pytest.raises(ValueError, match=match):
            basketball.BasketballInHoop(**kwargs).validate()
    basketball.BasketballInHoop().validate()  # the defaults are valid
