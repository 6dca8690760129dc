"""Open drawer: success, layouts, geometry, collision pairs, the scripted expert, registration.

One module fixture rolls the expert out for 8 episodes with one jitted vmapped
step and one jitted vmapped expert in a host loop (as ``test_tabletop_box.py``
does: a scan over vmapped MJX steps compiles far slower on XLA:CPU). Under
pytest-xdist the module stays on one worker (``conftest.py`` groups by module),
so the fixture compiles once.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from tabletop_sim import expert_rollout

from envs import registry
from envs.tabletop import drawer, robot, tasks
from envs.tabletop.env import Tabletop, build_mj_model
from lab import suites

NUM_EPISODES = 8
STEPS = 90  # the expert opens the drawer by about step 70


@pytest.fixture(scope="module")
def sim():
    return expert_rollout("open_drawer", drawer.make_expert, NUM_EPISODES, STEPS, seed=11)


def test_success_false_at_reset_true_on_hand_set_open_state(sim):
    env, task = sim.env, sim.env.task
    assert env.instruction == "open bottom drawer"  # RLBench's words, without "the"
    assert drawer.OpenDrawer(variation=2).instruction == "open top drawer"
    assert float(sim.start.metrics["success"].max()) == 0.0
    assert float(sim.start.done.max()) == 0.0
    chest = [0.19, -0.03, 0.2]
    opened = jnp.asarray(chest + [0.155, 0.0, 0.0, 0.0], jnp.float32)  # variation 0, bottom
    ajar = jnp.asarray(chest + [0.14, 0.0, 0.0, 0.0], jnp.float32)
    other = jnp.asarray(chest + [0.0, 0.17, 0.17, 0.0], jnp.float32)  # the wrong drawers open
    assert float(task.success(opened)) == 1.0 and float(task.reward(task.success(opened))) == 1.0
    assert float(task.success(ajar)) == 0.0 and float(task.success(other)) == 0.0
    # The middle drawer's episode (variation 1 in q) scores the middle opening only.
    middle = other.at[6].set(1.0)
    assert float(task.success(middle)) == 1.0 and float(task.success(opened.at[6].set(1.0))) == 0.0
    # Open by exactly success_distance, the handle sits on the target pose.
    at = opened.at[3].set(task.success_distance)
    np.testing.assert_allclose(
        np.asarray(task.object_pose(at)), np.asarray(task.target_pose(at)), atol=1e-6
    )
    # The env's state of a layout starts with every drawer shut.
    layout = drawer.ChestLayout(jnp.asarray(chest), variation=jnp.float32(2))
    s = env.state_at(layout, env.default_variation(None))
    q = np.asarray(env.task_q(s.pipeline_state.qpos))
    np.testing.assert_allclose(q, chest + [0.0, 0.0, 0.0, 2.0], atol=1e-6)
    assert int(s.info["task_variation"]) == 2
    assert float(s.metrics["success"]) == 0.0


def test_object_and_target_pose_by_hand():
    task = drawer.OpenDrawer()
    # Chest at the origin, yaw 0: the front is at x = -hx = -0.11, the bar 0.07 in front
    # of it, so x = -0.18; the bottom slot's centre is panel + slot / 2 up, with slot =
    # (0.27 - 2 x 0.01) / 3, so z = 0.01 + 0.25 / 6 = 0.051667. Open by 0.15 m: x = -0.33.
    q = jnp.zeros((7,), jnp.float32)
    np.testing.assert_allclose(
        np.asarray(task.object_pose(q)), [-0.18, 0.0, 0.051667, 0.0], atol=1e-5
    )
    np.testing.assert_allclose(
        np.asarray(task.target_pose(q)), [-0.33, 0.0, 0.051667, 0.0], atol=1e-5
    )
    # Turned by 90 deg, the chest's x is the world's y; the top drawer's bar is at
    # z = 0.01 + 2.5 x 0.25 / 3 = 0.218333, open by 0.05 m: y = 0.02 - 0.18 - 0.05.
    q = jnp.asarray([0.01, 0.02, np.pi / 2, 0.0, 0.0, 0.05, 2.0], jnp.float32)  # top
    np.testing.assert_allclose(
        np.asarray(task.object_pose(q)), [0.01, -0.21, 0.218333, np.pi / 2], atol=1e-5
    )


@pytest.mark.parametrize("which", drawer.DRAWERS)
def test_object_pose_is_the_simulated_handle(which):
    """The analytic handle centre (``object_pose``) matches MuJoCo's handle geom pose."""
    task = drawer.OpenDrawer()
    m = build_mj_model(task)
    d = mujoco.MjData(m)
    gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, drawer.handle_geom(which))
    k = float(drawer.DRAWERS.index(which))
    for q in ([0.2, -0.05, 0.3, 0.02, 0.1, 0.17, k], [0.17, 0.08, -0.35, 0.12, 0.0, 0.04, k]):
        d.qpos[: robot.NQ] = 0.0
        d.qpos[robot.NQ :] = q
        mujoco.mj_kinematics(m, d)
        pose = np.asarray(task.object_pose(jnp.asarray(q, jnp.float32)))
        np.testing.assert_allclose(pose[:3], d.geom_xpos[gid], atol=1e-5)
        assert pose[3] == pytest.approx(q[2], abs=1e-6)


def test_every_handle_and_the_hull_collide_and_the_hull_is_hidden():
    task = drawer.OpenDrawer()
    m = build_mj_model(task)
    chest = {m.body(drawer.CHEST).id} | {m.body(drawer.drawer_body(k)).id for k in drawer.DRAWERS}
    geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] in chest]
    colliding = {m.geom(g).name for g in geoms if m.geom_contype[g] or m.geom_conaffinity[g]}
    assert colliding == {drawer.handle_geom(k) for k in drawer.DRAWERS} | {drawer.HULL}
    pairs = [
        (m.geom(i).name, m.geom(j).name)
        for i in geoms
        for j in range(m.ngeom)
        if (m.geom_contype[i] & m.geom_conaffinity[j])
        or (m.geom_contype[j] & m.geom_conaffinity[i])
    ]
    assert len(pairs) == 4 * len(robot.COLLISION_GEOMS)  # 3 handles, hull x hand and two pads
    assert {p[1] for p in pairs} == set(robot.COLLISION_GEOMS)
    # Cameras see groups 0-2: every geom of the chest but the hull.
    visible = set(drawer.visible_geoms())
    assert visible | {drawer.HULL} == {m.geom(g).name for g in geoms}
    assert m.geom_group[m.geom(drawer.HULL).id] == 3
    assert all(m.geom_group[m.geom(n).id] <= 2 for n in visible)


def test_layouts_in_range_and_unsolved(sim):
    task = sim.env.task
    lay = jax.vmap(task.sample_layout)(jax.random.split(jax.random.PRNGKey(3), 512))
    pose = np.asarray(lay.chest_pose)
    assert pose[:, 0].min() >= task.region_x[0] and pose[:, 0].max() <= task.region_x[1]
    assert pose[:, 1].min() >= task.region_y[0] and pose[:, 1].max() <= task.region_y[1]
    assert np.abs(pose[:, 2]).max() <= task.max_yaw
    # Actually random: each coordinate spreads over most of its range.
    assert np.ptp(pose[:, 0]) > 0.8 * np.diff(task.region_x)[0]
    assert np.ptp(pose[:, 1]) > 0.8 * np.diff(task.region_y)[0]
    assert np.ptp(pose[:, 2]) > 0.8 * 2 * task.max_yaw
    q = jax.vmap(task.layout_qpos)(lay)
    assert float(np.abs(np.asarray(q[:, 3:6])).max()) == 0.0  # all drawers shut
    # The drawer to open ~ U{bottom, middle, top}: each about a third of 512 draws.
    counts = np.bincount(np.asarray(q[:, 6]).astype(int), minlength=3)
    assert counts.sum() == 512 and counts.min() > 130
    assert float(jax.vmap(task.success)(q).max()) == 0.0
    # The reset states of the rollout came from the same law.
    q0 = np.asarray(sim.start.pipeline_state.qpos[:, robot.NQ :])
    assert np.all((q0[:, 0] >= task.region_x[0]) & (q0[:, 0] <= task.region_x[1]))


@pytest.mark.slow
def test_expert_opens_the_drawer_in_every_episode(sim):
    task = sim.env.task
    nq = robot.NQ
    final_q = np.asarray(sim.final.pipeline_state.qpos[:, nq:])
    k = final_q[:, 6].astype(int)
    assert set(k) == {0, 1, 2}  # the seed's 8 episodes ask for every drawer
    # The drawer slides only when pulled (damped, with dry friction): an expert that
    # never hooks the handle scores 0.
    assert sim.success.max(axis=1).mean() == 1.0
    opening = final_q[np.arange(len(k)), 3 + k]
    assert np.all(opening >= task.success_distance)  # and it stays open
    assert np.all(opening <= task.max_travel)
    others = final_q[:, 3:6][np.arange(3)[None] != k[:, None]]
    # The other drawers stay (about) shut: the hand box passing the handles above the
    # chosen one on its way down nudges them by up to 1.3 cm.
    assert np.abs(others).max() < 0.025
    # The chest stays (about) where the layout put it while the gripper pulls.
    drift = final_q[:, :3] - np.asarray(sim.start.pipeline_state.qpos[:, nq : nq + 3])
    assert np.abs(drift[:, :2]).max() < 0.03 and np.abs(drift[:, 2]).max() < 0.05
    # Success comes after the approach and descent, not at once.
    first = np.argmax(sim.success > 0, axis=1)
    assert first.min() > 30


def test_registered(sim):
    assert "open_drawer" in registry.names()
    assert tasks.TASKS["open_drawer"] is drawer.OpenDrawer
    env = registry.make("open_drawer", render=False)
    assert isinstance(env, Tabletop) and env.task.name == "open_drawer"
    assert env.mj_model.nq == robot.NQ + drawer.OpenDrawer.nq
    assert callable(registry.make_expert("open_drawer", env, travel_height=0.3))
    assert isinstance(registry.spec("open_drawer").expert_config_cls(), drawer.ExpertConfig)
    ids = suites.geom_ids(sim.env, "open_drawer", "object")
    assert len(ids) == len(drawer.visible_geoms())
    assert sim.env.mj_model.geom(drawer.HULL).id not in ids
    assert "open_drawer" in suites.TABLE_REGIONS


def test_bad_task_settings_error():
    with pytest.raises(ValueError, match="variation"):
        drawer.OpenDrawer(variation=3).validate()
    with pytest.raises(ValueError, match="region_x"):
        drawer.OpenDrawer(region_x=(0.2, 0.1)).validate()
    with pytest.raises(ValueError, match="success_distance"):
        drawer.OpenDrawer(success_distance=0.19).validate()  # past the 0.18 m stop
    with pytest.raises(ValueError, match="success_distance"):
        drawer.OpenDrawer(max_travel=0.25).validate()  # longer than the 0.2 m tray
    with pytest.raises(ValueError, match="handle_standoff"):
        drawer.OpenDrawer(handle_standoff=0.04).validate()
    with pytest.raises(ValueError, match="max_yaw"):
        drawer.OpenDrawer(max_yaw=1.0).validate()
    with pytest.raises(ValueError, match="panel"):
        drawer.OpenDrawer(panel=0.05).validate()
    with pytest.raises(ValueError, match="dimensions"):
        drawer.OpenDrawer(chest_half=(0.11, 0.0, 0.12)).validate()
    with pytest.raises(ValueError, match="drawer_mass"):
        drawer.OpenDrawer(drawer_mass=0.0).validate()
    for k in (-1, 0, 1, 2):
        drawer.OpenDrawer(variation=k).validate()  # the defaults are valid
