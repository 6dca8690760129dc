"""The box pick-and-place stand-ins (``envs.tabletop.boxplace``, not LIBERO's tasks):
registration, cameras, success, layouts, collision pairs, the pick-and-place expert in
MJX on a plate task and a basket task, the ``boxplace-mask`` suite and the multi-task
presets.

Two module fixtures roll the expert out (``tabletop_sim.expert_rollout``): the Goal
stand-in "put the cream cheese on the plate" (two items, a plate and a basket) and the
Object stand-in "pick up the milk and place it in the basket" (four items, the tall
milk carton grasped below its top).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from tabletop_sim import colliding_pairs, expert_rollout

from envs import registry
from envs.tabletop import boxplace, robot, scene, tasks
from envs.tabletop.env import Tabletop, TabletopConfig
from lab import suites
from lab.configs.imitation import PRESETS

STEPS = 150  # the env's episode; the expert needs about 75-115 steps
GOAL = "boxplace_goal_cheese_plate"
MILK = "boxplace_object_milk"


@pytest.fixture(scope="module")
def goal_sim():
    return expert_rollout(GOAL, boxplace.make_expert, 4, STEPS, seed=3)


@pytest.fixture(scope="module")
def milk_sim():
    return expert_rollout(MILK, boxplace.make_expert, 4, STEPS, seed=5)


def _item_qpos(sim, i):
    """[E, T, 3] positions of item ``i`` over the rollout."""
    a = robot.NQ + 7 * i
    return sim.qpos[:, :, a : a + 3]


# -- the suites ----------------------------------------------------------------------------


def test_three_suites_of_four_registered_with_instructions():
    assert set(boxplace.SUITES) == {"boxplace_object", "boxplace_spatial", "boxplace_goal"}
    for suite, members in boxplace.SUITES.items():
        assert len(members) == 4
        assert len({t.instruction for t in members}) == 4, suite
        for t in members:
            assert t.suite == suite and t.name.startswith(suite)
            assert t.name in registry.names() and tasks.make_task(t.name) is t
            t.validate()
    obj = boxplace.SUITES["boxplace_object"]
    # LIBERO-Object: one scene, another grocery to pick each task, always the basket.
    assert {t.target for t in obj} == {0, 1, 2, 3} and len({t.items for t in obj}) == 1
    for t in obj:
        assert t.instruction == f"pick up the {t.item.label} and place it in the basket"
        assert t.receptacle.kind == boxplace.BASKET and not t.arrangement
    # LIBERO-Spatial: two identical blocks, each task its own layout, always the plate.
    spatial = boxplace.SUITES["boxplace_spatial"]
    a, b = boxplace.BLOCKS
    assert (a.half, a.rgb, a.label) == (b.half, b.rgb, b.label)
    assert len({(t.slots, tuple(f.region for f in t.fixtures)) for t in spatial}) == 4
    assert {t.receptacle.kind for t in spatial} == {boxplace.PLATE}
    # LIBERO-Goal: one scene and layout, four goals (item x receptacle).
    goal = boxplace.SUITES["boxplace_goal"]
    assert len({(t.items, t.fixtures, t.slots) for t in goal}) == 1
    assert {(t.target, t.place) for t in goal} == {(0, 0), (0, 1), (1, 0), (1, 1)}
    assert tasks.make_task(GOAL).instruction == "put the cream cheese on the plate"


def test_default_cameras_are_agent_view_and_eye_in_hand():
    env = Tabletop(TabletopConfig(task=GOAL, render=False))
    assert env.camera_names == ("front", "wrist") == boxplace.CAMERAS
    assert env.instruction == "put the cream cheese on the plate"
    # The config's camera list wins, the overhead camera comes last; Colosseum tasks
    # keep DisDP's four.
    env = Tabletop(TabletopConfig(task=GOAL, render=False, cameras=("wrist",), overhead=True))
    assert env.camera_names == ("wrist", scene.OVERHEAD)
    env = Tabletop(TabletopConfig(task="close_box", render=False))
    assert env.camera_names == scene.CAMERA_ORDER
    for bad in (("front", "front"), ("side",)):
        with pytest.raises(ValueError, match="cameras must be distinct names"):
            TabletopConfig(task=GOAL, cameras=bad).validate()
    with pytest.raises(ValueError, match="in cameras already"):
        TabletopConfig(task=GOAL, cameras=("overhead",), overhead=True).validate()


def test_two_camera_render_shapes():
    env = Tabletop(TabletopConfig(task=GOAL, height=8, width=8))
    assert env.observation_size["rgb"] == (2, 8, 8, 3)
    assert env.default_variation(jax.random.PRNGKey(0)).cam_pos_offset.shape[0] == 2


# -- success, poses, layouts ---------------------------------------------------------------


def _goal_layout(task, item_xyz, fixture_xy=((0.18, 0.12), (0.18, -0.11))):
    poses = [[0.0, 0.1, task.items[0].half[2], 0.0], [-0.06, -0.1, task.items[1].half[2], 0.3]]
    poses[task.target] = [*item_xyz, 0.7]
    return boxplace.PickPlaceLayout(
        item_poses=jnp.asarray(poses, jnp.float32), fixture_xy=jnp.asarray(fixture_xy)
    )


def test_success_false_at_reset_true_on_hand_set_state(goal_sim):
    env, task = goal_sim.env, goal_sim.env.task
    assert float(goal_sim.start.metrics["success"].max()) == 0.0
    var = env.default_variation(jax.random.PRNGKey(0))
    state_at = jax.jit(env.state_at)
    rest = task.receptacle.top() + task.item.half[2]  # 0.01 + 0.012 on the plate
    assert rest == pytest.approx(0.022)

    def success(x, y, z):
        return float(state_at(_goal_layout(task, (x, y, z)), var).metrics["success"])

    assert success(0.18, 0.12, rest) == 1.0
    assert success(0.18 + 0.04, 0.12 - 0.04, rest) == 1.0  # inside the 4.5 cm square
    assert success(0.18 + 0.05, 0.12, rest) == 0.0  # just outside it
    assert success(0.18, 0.12, rest + 0.015) == 0.0  # held at the expert's release height
    assert success(0.18, -0.11, 0.008 + task.item.half[2]) == 0.0  # in the basket instead
    assert success(0.0, 0.0, task.item.half[2]) == 0.0  # on the table
    # The other item on the plate does not count.
    other = dataclasses.replace(task, target=1)
    q = env.task_q(state_at(_goal_layout(other, (0.18, 0.12, 0.025)), var).pipeline_state.qpos)
    assert float(task.success(q)) == 0.0 and float(other.success(q)) == 1.0


def test_poses_by_hand():
    task = tasks.make_task("boxplace_goal_butter_basket")
    quat = [np.cos(0.25), 0.0, 0.0, np.sin(0.25)]  # yaw 0.5
    q = jnp.asarray(
        [0, 0, 0.012, 1, 0, 0, 0] + [0.01, -0.02, 0.015, *quat] + [0.18, 0.12, 0.17, -0.1],
        jnp.float32,
    )
    assert task.nq == 18 and task.target == 1 and task.place == 1
    np.testing.assert_allclose(
        np.asarray(task.object_pose(q)), [0.01, -0.02, 0.015, 0.5], atol=1e-6
    )
    # The basket's floor top is 8 mm up; butter's half height 1.5 cm.
    np.testing.assert_allclose(np.asarray(task.place_centre(q)), [0.17, -0.1, 0.008], atol=1e-7)
    np.testing.assert_allclose(np.asarray(task.target_pose(q)), [0.17, -0.1, 0.023, 0], atol=1e-6)
    assert task.clearance_height() == pytest.approx(boxplace.Fixture.WALL_HEIGHT)


@pytest.mark.parametrize("name", ["boxplace_object_butter", "boxplace_spatial_cookie_box"])
def test_layouts_in_range_apart_and_unsolved(name):
    task = tasks.make_task(name)
    keys = jax.random.split(jax.random.PRNGKey(1), 256)
    layouts = jax.vmap(task.sample_layout)(keys)
    poses, fix = np.asarray(layouts.item_poses), np.asarray(layouts.fixture_xy)
    slots = np.asarray(task.slots)
    # Each item within jitter of a slot (its own under an arrangement), items in distinct
    # slots, yaws in range, resting on the table.
    d = np.abs(poses[:, :, None, :2] - slots[None, None]).max(-1)  # [K, N, S]
    nearest = d.argmin(-1)
    assert (d.min(-1) <= task.jitter + 1e-6).all()
    if task.arrangement:
        assert (nearest == np.asarray(task.arrangement)).all()
    else:  # a random permutation: every slot used in some episode, never twice in one
        assert len(set(nearest.ravel())) == len(slots)
    assert all(len(set(row)) == len(row) for row in nearest)
    assert (np.abs(poses[..., 3]) <= task.max_yaw + 1e-6).all()
    np.testing.assert_allclose(
        poses[..., 2], np.broadcast_to([i.half[2] for i in task.items], poses.shape[:2])
    )
    for f, fixture in enumerate(task.fixtures):
        (x0, x1), (y0, y1) = fixture.region
        assert (fix[:, f, 0] >= x0 - 1e-6).all() and (fix[:, f, 0] <= x1 + 1e-6).all()
        assert (fix[:, f, 1] >= y0 - 1e-6).all() and (fix[:, f, 1] <= y1 + 1e-6).all()
        # Items clear of every fixture's footprint, with room for the open pads.
        gap = np.linalg.norm(poses[:, :, :2] - fix[:, f, None, :], axis=-1)
        assert gap.min() > fixture.footprint() + 0.05, (name, fixture.name)
    q = jax.vmap(task.layout_qpos)(layouts)
    assert float(jax.vmap(task.success)(q).max()) == 0.0


def test_colliding_pairs(milk_sim):
    m = milk_sim.env.mj_model
    task = milk_sim.env.task

    pairs = colliding_pairs(m)
    names = {it.name for it in task.items}
    for it in task.items:  # table, hand, pads, the basket's hidden floor; no other item
        touching = {p[0] if p[1] == it.name else p[1] for p in pairs if it.name in p}
        assert touching == {"table", "basket_top"} | set(robot.COLLISION_GEOMS)
        assert not touching & names
    assert len(pairs) == task.colliding_pairs() + len(robot.COLLISION_GEOMS) == 20 + 3
    for name in task.receptacle.geoms():  # the basket's floor and walls are visual
        g = m.geom(name).id
        assert m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0


# -- the expert ----------------------------------------------------------------------------


def _check_pick_and_place(sim):
    task = sim.env.task
    item = _item_qpos(sim, task.target)  # [E, T, 3]
    assert sim.success[:, -1].all(), sim.success.sum(1)
    first = sim.success.argmax(1)
    assert (first > 40).all()  # a grasp, a carry and a release take time
    # Carried above everything on the table: the item's bottom cleared the tallest thing.
    bottom = item[..., 2] - task.item.half[2]
    assert (bottom.max(1) > task.clearance_height() + 0.01).all()
    # Resting at the end on the receptacle's top, gripper open above it; the other items
    # stayed where they were (within 1 cm).
    np.testing.assert_allclose(
        item[:, -1, 2], task.receptacle.top() + task.item.half[2], atol=0.004
    )
    assert (sim.width[:, -1] > 0.07).all()
    for i in range(len(task.items)):
        if i != task.target:
            moved = np.linalg.norm(_item_qpos(sim, i)[:, -1] - _item_qpos(sim, i)[:, 0], axis=-1)
            assert moved.max() < 0.01, (task.items[i].name, moved)


@pytest.mark.slow
def test_expert_puts_the_cream_cheese_on_the_plate(goal_sim):
    _check_pick_and_place(goal_sim)


@pytest.mark.slow
def test_expert_puts_the_milk_in_the_basket_grasped_below_its_top(milk_sim):
    _check_pick_and_place(milk_sim)
    task = milk_sim.env.task
    cfg = boxplace.ExpertConfig()
    # The 6 cm carton is held 2.5 cm below its top (the hand box stays clear of it), a
    # flat item 3 mm above its centre.
    assert boxplace.grasp_offset(task.item, cfg) == pytest.approx(0.03 - cfg.grip_depth)
    assert boxplace.grasp_offset(boxplace.CREAM_CHEESE, cfg) == pytest.approx(cfg.grasp_offset)
    item = _item_qpos(milk_sim, task.target)
    lifted = item[..., 2] > task.item.half[2] + 0.02
    gap = milk_sim.tcp[..., 2] - item[..., 2]
    np.testing.assert_allclose(gap[lifted], boxplace.grasp_offset(task.item, cfg), atol=0.006)


# -- evaluation suite and presets ----------------------------------------------------------


def test_boxplace_mask_suite(goal_sim):
    suite = suites.make_suite("boxplace-mask", goal_sim.env)
    assert suite.condition_names == ["nominal", "mask:front", "mask:wrist"]
    assert [c.mask for c in suite.conditions[1:]] == [(0.0, 1.0), (1.0, 0.0)]
    with pytest.raises(ValueError, match="use boxplace-mask"):
        suites.make_suite("colosseum-mask", goal_sim.env)
    with pytest.raises(ValueError, match="is for the box pick-and-place stand-ins"):
        suites.make_suite("boxplace-mask", Tabletop(TabletopConfig(task="close_box", render=False)))
    wrist = Tabletop(TabletopConfig(task=GOAL, render=False, cameras=("wrist", "front")))
    with pytest.raises(ValueError, match="needs the LIBERO cameras"):
        suites.make_suite("boxplace-mask", wrist)
    # The Colosseum's 8 variation settings x {both cameras, each dropped}.
    grid = suites.make_suite("boxplace-variations", goal_sim.env)
    assert len(grid.conditions) == 8 * 3
    assert {c.mask for c in grid.conditions} == {None, (0.0, 1.0), (1.0, 0.0)}
    # The Colosseum's factors act on the item and its receptacle.
    ids = suites.geom_ids(goal_sim.env, GOAL, "object")
    names = {mujoco.mj_id2name(goal_sim.env.mj_model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in ids}
    assert names == {"cream_cheese", "plate_body"}


def test_boxplace_presets():
    for suite in ("object", "spatial", "goal"):
        for method in ("bc", "disbc", "beso", "beso-dropout", "disdp"):
            cfg = PRESETS[f"boxplace-{suite}-{method}"]()
            members = tuple(t.name for t in boxplace.SUITES[f"boxplace_{suite}"])
            assert cfg.data.tasks == members and cfg.policy.num_tasks is None  # from the envs
            assert cfg.policy.num_cams is None and cfg.policy.image_size == 128
            assert cfg.data.num_demos == 50 and cfg.eval.episodes == 50
    assert PRESETS["boxplace-goal-disdp"]().policy.representation.kind == "disentangled"
    assert PRESETS["boxplace-goal-beso-dropout"]().policy.representation.camera_dropout == 0.1


def test_bad_task_settings_error():
    task = tasks.make_task(GOAL)
    for bad, match in (
        (dict(target=2), "not an item index"),
        (dict(place=5), "not a receptacle index"),
        (dict(slots=((-0.06, 0.1), (-0.06, 0.05))), "too close for the gripper"),
        (dict(slots=((0.12, 0.12), (-0.06, -0.1))), "comes within"),
        (dict(arrangement=(0, 0)), "its own slot"),
        (dict(items=(boxplace.CREAM_CHEESE, dataclasses.replace(boxplace.BUTTER, half=(0.05, 0.04, 0.02)))), "half extents"),
        (dict(items=(boxplace.CREAM_CHEESE, dataclasses.replace(boxplace.BUTTER, name="cream_cheese"))), "names must differ"),
        (dict(item_solref=(0.001, 1.0)), "time constant"),
    ):  # fmt: skip
        with pytest.raises(ValueError, match=match):
            dataclasses.replace(task, **bad).validate()
    spatial = tasks.make_task("boxplace_spatial_centre")
    with pytest.raises(ValueError, match="not a receptacle index"):
        dataclasses.replace(spatial, place=1).validate()  # the ramekin is a landmark
