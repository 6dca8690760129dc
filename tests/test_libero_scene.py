"""LIBERO-Object built from its files (``envs.tabletop.libero_scene``): the scene of every
task, registration on LIBERO's defaults, placement in the MJX scene (where the sampler
says, at rest after settling), LIBERO's goal on MJX states (false at reset, true on a
hand-placed solved state, false just outside the basket and high above it), and, slow,
the expert's success over a small batch.

One module fixture builds LIBERO's "pick up the milk and place it in the basket" env
(no rendering) and compiles its batched reset and step once.
"""

from __future__ import annotations

import json
import pathlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from tabletop_sim import colliding_pairs, expert_rollout, hold_actions, libero_sim

from envs import registry
from envs.tabletop import bddl, boxplace, robot, tasks
from envs.tabletop import libero_env as le
from envs.tabletop import libero_placement as lpl
from envs.tabletop import libero_predicates as lp
from envs.tabletop import libero_scene as ls
from envs.tabletop.env import Tabletop, build_mj_model

MILK = "libero-object-07"
RESULTS = pathlib.Path(__file__).parents[1] / "docs" / "results" / "libero-experts"


@pytest.fixture(scope="module")
def milk():
    return libero_sim(MILK, seed=11)


# -- the scenes -------------------------------------------------------------------------


def test_every_object_task_builds_registered_on_libero_defaults():
    suite = ls.SUITES["libero_object"]
    assert [t.index for t in suite] == list(range(10))
    for t, problem in zip(suite, bddl.load_suite("libero_object"), strict=True):
        t.validate()
        assert t.problem == problem and t.instruction == problem.benchmark_language
        assert t.name == f"libero-object-{t.index:02d}" and tasks.make_task(t.name) is t
        assert t.name not in boxplace.TASKS  # never a stand-in's name
        m = build_mj_model(t)
        assert m.nq == robot.NQ + t.nq
        # Every entity is a body of its name, in LIBERO's model order; the boxes at
        # LIBERO's extents (half diagonal = horizontal_radius, height = top - bottom).
        for name, cat, shape in zip(t.entities, t.categories, t.shapes, strict=True):
            assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name) >= 0
            if shape is None:
                assert cat == "basket"
                continue
            e = lp.EXTENTS[cat]
            size = m.geom_size[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)]
            np.testing.assert_allclose(np.hypot(size[0], size[1]), e.horizontal_radius, rtol=1e-6)
            np.testing.assert_allclose(2 * size[2], e.top - e.bottom, rtol=1e-6)
        # The basket's walls stand just outside its contain_region, whose half side the
        # In check reads; objects collide with the floor, gripper and basket floor only.
        basket = t.entities[t.container]
        wall = m.geom_size[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{basket}_wall0")]
        assert wall[1] == pytest.approx(ls.BASKET_INNER + ls.BASKET_WALL)
        pairs = colliding_pairs(m)
        boxes = [n for n, s in zip(t.entities, t.shapes, strict=True) if s is not None]
        assert not any(a in boxes and b in boxes for a, b in pairs)
        assert all((n, f"{basket}_top") in pairs or (f"{basket}_top", n) in pairs for n in boxes)
    env = registry.make(MILK, render=False)
    c = env.config
    assert (c.height, c.width, c.control_dt, c.episode_steps) == (128, 128, 0.05, 260)
    assert env.camera_names == ls.CAMERAS == ("front", "wrist")
    assert env.instruction == "pick up the milk and place it in the basket"


def test_builder_makes_all_thirty_scenes_and_refuses_a_fixture_it_lacks(monkeypatch):
    for suite in ("libero_object", "libero_spatial", "libero_goal"):
        for i in range(10):
            ls.LiberoTask(suite, i).validate()
    rack = ls.LiberoTask("libero_goal", 9)  # "put the wine bottle on the wine rack"
    assert "wine_rack" in [f.category for f in rack.problem.fixtures]
    monkeypatch.setattr(ls, "FIXTURES", tuple(f for f in ls.FIXTURES if f != "wine_rack"))
    with pytest.raises(ValueError, match=r"fixtures \['wine_rack'\].*no primitives"):
        rack.validate()


def test_category_yaw_is_the_heading_libero_s_quaternion_gives_the_x_axis():
    assert ls.category_yaw("basket") == pytest.approx(np.pi / 2)  # (s, 0, 0, s): 90 deg
    assert abs(ls.category_yaw("butter")) == pytest.approx(np.pi)  # (0, 0, 0, 1): 180 deg
    assert ls.category_yaw("milk") == pytest.approx(np.pi / 2)  # (.5, .5, .5, .5): x -> y


# -- placement and goal in the MJX scene -------------------------------------------------------


@pytest.mark.slow
def test_placement_lands_where_the_sampler_says_and_rests(milk):
    env, reset, step, keys = milk
    task = env.task
    state = reset(keys)
    place = jax.vmap(lambda k: task.sample_layout(jax.random.split(k)[0]))(keys)
    assert bool(np.asarray(place.ok).all())
    q0 = np.asarray(state.pipeline_state.qpos[:, robot.NQ :])
    pos0 = np.asarray(jax.vmap(task.entity_pos)(jnp.asarray(q0)))
    # x, y as drawn, moved into our world; z the box's resting height (basket: 0).
    np.testing.assert_allclose(
        pos0[..., :2], np.asarray(place.pos[..., :2]) + task.origin()[:2], atol=1e-6
    )
    rest = np.asarray([0.0 if s is None else s.half[2] for s in task.shapes])
    np.testing.assert_allclose(pos0[..., 2], np.broadcast_to(rest, pos0[..., 2].shape))
    for _ in range(10):  # half a second with the arm held
        state = step(state, hold_actions(len(keys)))
    pos1 = np.asarray(jax.vmap(task.entity_pos)(state.pipeline_state.qpos[:, robot.NQ :]))
    assert np.abs(pos1 - pos0).max() < 2e-3
    assert float(np.asarray(state.metrics["success"]).max()) == 0.0


def _solved_q(task, q, target_xy, target_z):
    """``q`` with the goal's object moved to ``target_xy`` [2] at ``target_z``."""
    a = task.q_index[task.target]
    return q.at[a : a + 2].set(target_xy).at[a + 2].set(target_z)


def test_goal_false_at_reset_true_on_a_hand_placed_solved_state(milk):
    env, reset, step, keys = milk
    task = env.task
    state = reset(keys)
    assert float(np.asarray(state.metrics["success"]).max()) == 0.0
    q = state.pipeline_state.qpos[:, robot.NQ :]
    floor = jax.vmap(task.container_floor)(q)
    half = task.shapes[task.target].half
    # The milk standing on the basket's floor, 2 cm off its centre: then settled in MJX.
    solved = jax.vmap(lambda qq, f: _solved_q(task, qq, f[:2] + 0.02, f[2] + half[2]))(q, floor)
    data = state.pipeline_state.replace(
        qpos=state.pipeline_state.qpos.at[:, robot.NQ :].set(solved)
    )
    placed = state.replace(pipeline_state=data, done=jnp.zeros_like(state.done))
    for _ in range(5):
        placed = step(placed, hold_actions(len(keys)))
    assert np.asarray(placed.metrics["success"]).tolist() == [1.0] * len(keys)
    qs = placed.pipeline_state.qpos[:, robot.NQ :]
    inside = np.asarray(jax.vmap(task.object_pose)(qs))[:, :2] - np.asarray(floor)[:, :2]
    np.testing.assert_allclose(inside, 0.02, atol=3e-3)  # it stays where it was put
    # Just outside the contain_region's side, or 20 cm above the basket: not in it.
    out_x = ls.BASKET_INNER + 0.003
    for dxy, z in (((out_x, 0.0), half[2]), ((0.0, out_x), half[2]), ((0.0, 0.0), 0.2)):
        bad = jax.vmap(
            lambda qq, f, d=dxy, z=z: _solved_q(task, qq, f[:2] + jnp.asarray(d), f[2] + z)
        )(q, floor)
        assert float(jnp.max(jax.vmap(task.success)(bad))) == 0.0, (dxy, z)
    # LIBERO's own check on the same states (LIBERO's frame): In(milk_1, basket's region).
    state_l = jax.vmap(task.scene_state)(solved)
    assert bool(np.asarray(task.goal(state_l)).all())


def test_scene_state_is_libero_s_frame():
    task = ls.TASKS[MILK]
    place = task.sample_layout(jax.random.PRNGKey(0))
    s = task.scene_state(task.layout_qpos(place))
    np.testing.assert_allclose(s.pos[:, :2], place.pos[:, :2], atol=1e-6)
    # The floor at LIBERO's workspace z = 0.035: a box's centre half its height above.
    rest = np.asarray([0.0 if sh is None else sh.half[2] for sh in task.shapes])
    np.testing.assert_allclose(s.pos[:, 2], rest + 0.035, atol=1e-6)
    np.testing.assert_allclose(s.quat[task.container], lpl.LIBERO_QUAT["basket"])


# -- the expert ------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("name", ["libero-object-03", "libero-object-06"])
def test_expert_puts_the_object_in_the_basket(name):
    """bbq sauce (the tallest, thinnest box) and butter (the smallest)."""
    sim = expert_rollout(name, ls.make_expert, 4, ls.EPISODE_STEPS, seed=2)
    assert float(sim.start.metrics["success"].max()) == 0.0
    assert sim.success.max(1).tolist() == [1.0] * 4


def test_measured_success_is_recorded_for_every_built_task():
    """The figures in docs/libero.md come from ``python -m envs.tabletop.libero_env``'s
    output, kept under docs/results/libero-experts/ (one JSON line per task and range,
    one file per suite)."""
    rows = []
    for suite in ls.SUITES:
        lines = (RESULTS / f"{suite}.jsonl").read_text().splitlines()
        rows.extend(json.loads(x) for x in lines)
    assert {r["task"] for r in rows} == set(ls.TASKS)
    for name in ls.TASKS:  # a task's rows: disjoint episode ranges of one seed
        mine = sorted((r["start"], r["episodes"], r["seed"]) for r in rows if r["task"] == name)
        assert len({s for _, _, s in mine}) == 1
        assert all(a + n <= b for (a, n, _), (b, _, _) in zip(mine, mine[1:], strict=False))
    for r in rows:
        assert 0 <= r["successes"] <= r["episodes"] and r["episodes"] >= 50
        assert r["success_rate"] == pytest.approx(r["successes"] / r["episodes"])
    table = lp.tasks_markdown(le.expert_table(rows))
    doc = (pathlib.Path(__file__).parents[1] / "docs" / "libero.md").read_text()
    assert table in doc


def test_libero_mask_suite_runs_on_libero_object():
    """``lab.suites``' LIBERO dropout suite (nominal, agent view dropped, eye-in-hand
    dropped) builds on a LIBERO-Object env: the same two cameras as the stand-ins."""
    from lab import suites

    env = Tabletop(le.LiberoConfig(task=MILK, height=8, width=8))
    suite = suites.libero_mask(env)
    assert suite.task == MILK
    assert [c.name for c in suite.conditions] == ["nominal", "mask:front", "mask:wrist"]
