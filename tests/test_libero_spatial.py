"""LIBERO-Spatial built from its files (``envs.tabletop.libero_scene``): the ten scenes
(cabinet with its sliding top drawer, stove, plate, cookie box, ramekin, two bowls) and
their collision, objects resting where the init atoms put them (MuJoCo's own kinematics
as the reference), LIBERO's ``On(bowl, plate)`` on hand-made states, the MJX scene at
rest and solved by hand, ``train.collect`` on one task, and, slow, the expert.

One module fixture builds "pick up the black bowl in the top drawer of the wooden
cabinet and place it on the plate" (no rendering) and compiles its batched reset and
step once.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from tabletop_sim import colliding_pairs, hold_actions, libero_sim

from envs import registry
from envs.tabletop import bddl, boxplace, robot, tasks
from envs.tabletop import libero_env as le
from envs.tabletop import libero_predicates as lp
from envs.tabletop import libero_scene as ls
from envs.tabletop.env import build_mj_model

SUITE = ls.SUITES["libero_spatial"]
DRAWER = "libero-spatial-04"  # the bowl in the top drawer (LIBERO's task order)
SURFACES = (
    "plate_1",
    "cookies_1",
    "glazed_rim_porcelain_ramekin_1",
    "wooden_cabinet_1_top",
    "wooden_cabinet_1_drawer_floor",
    "flat_stove_1_burner",
)
BOWLS = ("akita_black_bowl_1", "akita_black_bowl_2")


@pytest.fixture(scope="module")
def drawer():
    return libero_sim(DRAWER, seed=5)


def _geom(m, name):
    return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)


# -- the scenes -------------------------------------------------------------------------


def test_every_spatial_task_builds_registered_and_collides_as_documented():
    assert [t.index for t in SUITE] == list(range(10))
    for t, problem in zip(SUITE, bddl.load_suite("libero_spatial"), strict=True):
        t.validate()
        assert t.problem == problem and t.instruction == problem.benchmark_language
        assert t.name == f"libero-spatial-{t.index:02d}" and tasks.make_task(t.name) is t
        assert t.name not in boxplace.TASKS
        # The goal's bowl is the one the instruction names: akita_black_bowl_1, to plate_1.
        assert (t.entities[t.target], t.entities[t.container]) == ("akita_black_bowl_1", "plate_1")
        m = build_mj_model(t)
        assert m.nq == robot.NQ + t.nq == robot.NQ + 2 * 7 + 3 * 2 + 4 + 3
        for name in BOWLS:  # boxes of PRIMITIVES' size: 6 cm square, LIBERO's 5 cm tall
            np.testing.assert_allclose(m.geom_size[_geom(m, name)], (0.03, 0.03, 0.025))
        # The drawer slides along the cabinet's y in LIBERO's range.
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "wooden_cabinet_1_top_level")
        np.testing.assert_allclose(m.jnt_range[j], (-0.16, 0.01))
        pairs = colliding_pairs(m)

        def touch(a, b, pairs=pairs):
            return (a, b) in pairs or (b, a) in pairs

        assert all(touch(b, s) for b in BOWLS for s in SURFACES)
        assert not touch(*BOWLS)
        for s in SURFACES:  # the supports touch the bowls only: not the table or gripper
            assert not touch(s, "table")
            assert not any(touch(s, g) for g in robot.COLLISION_GEOMS)
        # The cabinet's and stove's other parts are visual.
        for p in ls.FIXTURE_PARTS["wooden_cabinet"]:
            if not p.surface:
                g = _geom(m, f"wooden_cabinet_1_{p.name}")
                assert m.geom_contype[g] == m.geom_conaffinity[g] == 0
    env = registry.make(DRAWER, render=False)
    c = env.config
    assert (c.height, c.width, c.control_dt, c.episode_steps) == (128, 128, 0.05, 260)
    assert env.instruction == (
        "pick up the black bowl in the top drawer of the wooden cabinet and place it on the plate"
    )


def test_objects_rest_where_the_init_atoms_put_them():
    """MuJoCo's kinematics of ``layout_qpos``: every bowl's bottom lies on the top face of
    what its init atom names (the table, the cookie box, the ramekin, the cabinet's top,
    the drawer's floor, the stove's burner) and inside its footprint; the drawer stands
    as the init says (open in LIBERO's [-0.16, -0.14] for task 4, shut otherwise)."""
    support_of = {
        "cookies_1": "cookies_1",
        "glazed_rim_porcelain_ramekin_1": "glazed_rim_porcelain_ramekin_1",
        "wooden_cabinet_1_top_side": "wooden_cabinet_1_top",
        "wooden_cabinet_1_top_region": "wooden_cabinet_1_drawer_floor",
        "flat_stove_1_cook_region": "flat_stove_1_burner",
    }
    seen = set()
    for t in SUITE:
        m = build_mj_model(t)
        d = mujoco.MjData(m)
        opened = any(a.predicate == "Open" for a in t.problem.init)
        for s in range(3):
            place = t.sample_layout(jax.random.PRNGKey(s))
            d.qpos[robot.NQ :] = np.asarray(t.layout_qpos(place))
            mujoco.mj_kinematics(m, d)
            drawer_q = d.qpos[robot.NQ + t.q_index[t.entities.index("wooden_cabinet_1")] + 3]
            assert (-0.16 <= drawer_q <= -0.14) if opened else drawer_q == 0.0
            for atom in t.problem.init:
                bowl, where = atom.args[0], atom.args[-1]
                if not bowl.startswith("akita"):
                    continue
                g = _geom(m, bowl)
                if where.startswith("main_table"):
                    assert d.geom_xpos[g][2] - m.geom_size[g][2] == pytest.approx(0.0, abs=1e-6)
                    seen.add("table")
                    continue
                sup = _geom(m, support_of[where])
                top = d.geom_xpos[sup][2] + m.geom_size[sup][2]
                bottom = d.geom_xpos[g][2] - m.geom_size[g][2]
                assert bottom == pytest.approx(top, abs=1e-5), (t.name, bowl, where)
                local = d.geom_xmat[sup].reshape(3, 3).T @ (d.geom_xpos[g] - d.geom_xpos[sup])
                assert (np.abs(local[:2]) < m.geom_size[sup][:2]).all(), (t.name, bowl, where)
                seen.add(where)
    assert seen == {"table", *support_of}


def _on_plate_q(task, q, dxy=(0.0, 0.0), dz=0.0, bowl="akita_black_bowl_1"):
    """``q`` with ``bowl`` resting on the plate's top at its centre + ``dxy``, ``dz`` above."""
    a = task.q_index[task.entities.index(bowl)]
    top = task.container_floor(q)
    half = task.shapes[task.target].half[2]
    xy = top[:2] + jnp.asarray(dxy)
    return q.at[a : a + 2].set(xy).at[a + 2].set(top[2] + half + dz)


def test_goal_on_bowl_plate_on_hand_made_states():
    """LIBERO's ``On(akita_black_bowl_1, plate_1)``: the bowl resting on the plate within
    0.03 m of its centre holds; 0.035 m off, 1.5 cm above it (where the expert lets go:
    no contact yet), or the other bowl on the plate does not; our state maps into
    LIBERO's frame by the origin."""
    t = ls.TASKS["libero-spatial-00"]
    q = t.layout_qpos(t.sample_layout(jax.random.PRNGKey(0)))
    assert not bool(t.goal_met(q))
    assert bool(t.goal_met(_on_plate_q(t, q, (0.02, 0.0))))
    assert bool(t.goal_met(_on_plate_q(t, q, (0.0, -0.02))))
    assert not bool(t.goal_met(_on_plate_q(t, q, (0.035, 0.0))))
    assert not bool(t.goal_met(_on_plate_q(t, q, dz=0.015)))
    assert bool(t.goal_met(_on_plate_q(t, q, dz=0.003)))
    assert not bool(t.goal_met(_on_plate_q(t, q, bowl="akita_black_bowl_2")))
    s = t.scene_state(_on_plate_q(t, q))
    plate, bowl = t.entities.index("plate_1"), t.entities.index("akita_black_bowl_1")
    assert bool(s.contact[plate, bowl]) and bool(
        lp.on_object(s.pos[plate], s.pos[bowl], s.contact[bowl, plate])
    )
    np.testing.assert_allclose(
        np.asarray(s.pos[plate, :2]),
        np.asarray(t.sample_layout(jax.random.PRNGKey(0)).pos[plate, :2]),
        atol=1e-6,
    )


# -- the MJX scene ---------------------------------------------------------------------------


@pytest.mark.slow
def test_drawer_scene_rests_and_a_bowl_put_on_the_plate_succeeds(drawer):
    env, reset, step, keys = drawer
    task = env.task
    state = reset(keys)
    assert float(np.asarray(state.metrics["success"]).max()) == 0.0
    q0 = state.pipeline_state.qpos[:, robot.NQ :]
    pos0 = np.asarray(jax.vmap(task.entity_pos)(q0))
    held = state
    for _ in range(10):  # half a second with the arm held
        held = step(held, hold_actions(len(keys)))
    q1 = held.pipeline_state.qpos[:, robot.NQ :]
    pos1 = np.asarray(jax.vmap(task.entity_pos)(q1))
    assert np.abs(pos1 - pos0).max() < 3e-3  # the bowls stay in the drawer and on top
    j = task.q_index[task.entities.index("wooden_cabinet_1")] + 3  # the top drawer's slide
    np.testing.assert_allclose(np.asarray(q1[:, j]), np.asarray(q0[:, j]), atol=1e-3)
    assert float(np.asarray(held.metrics["success"]).max()) == 0.0
    # The bowl put on the plate 1 cm off its centre, then settled in MJX: LIBERO's goal.
    solved = jax.vmap(lambda q: _on_plate_q(task, q, (0.01, 0.0), dz=0.002))(q0)
    data = state.pipeline_state.replace(
        qpos=state.pipeline_state.qpos.at[:, robot.NQ :].set(solved)
    )
    placed = state.replace(pipeline_state=data, done=jnp.zeros_like(state.done))
    for _ in range(5):
        placed = step(placed, hold_actions(len(keys)))
    assert np.asarray(placed.metrics["success"]).tolist() == [1.0] * len(keys)


@pytest.mark.slow
def test_collect_makes_demos_of_a_spatial_task(tmp_path):
    """``train.collect`` on LIBERO-Spatial's drawer task: a tiny store."""
    from lab.collect import CollectConfig, collect
    from mjxrobust.data import load_store

    out = tmp_path / "store"
    cfg = CollectConfig(env=DRAWER, episodes=2, steps=21, out=out, views=0, resolution=8)
    result = collect(cfg, progress=False)
    assert result["episodes"] == 2
    store = load_store(out, DRAWER)
    assert store.num_episodes == 2 and store.steps["qpos"].shape[:2] == (2, 21)
    assert store.steps["qpos"].shape[2] == robot.NQ + ls.TASKS[DRAWER].nq


# -- the expert ------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("name", ["libero-spatial-04", "libero-spatial-07"])
def test_expert_puts_the_named_bowl_on_the_plate(name):
    """From the open drawer and from the stove: at least 3 of 4 episodes (seed 3; the
    measured rate, docs/libero.md, is 648 of 650 episodes of seed 0, and one of
    these four stove episodes fails, not yet traced)."""
    r = le.measure_expert(name, episodes=4, seed=3, batch=4)
    assert r["successes"] >= 3


def test_expert_grasps_across_the_line_to_the_other_bowl():
    """Of the square bowl's two grasp axes the expert turns the hand so that its fingers
    (which close along the hand's y axis) lie across the line to the other bowl: bowl 2
    beside bowl 1 along y, the hand's yaw a quarter turn (fingers along x); along x, no
    turn (fingers along y). LIBERO-Object's expert keeps the nearest quarter turn."""
    t = ls.TASKS["libero-spatial-00"]
    q = t.layout_qpos(t.sample_layout(jax.random.PRNGKey(0)))
    a1, a2 = (t.q_index[t.entities.index(b)] for b in BOWLS)
    q = q.at[a1 : a1 + 3].set(jnp.asarray([0.1, 0.0, 0.025]))
    q = q.at[a1 + 3 : a1 + 7].set(jnp.asarray([1.0, 0.0, 0.0, 0.0]))  # bowl 1 at yaw 0
    cfg = ls.ExpertConfig()
    tcp, width = jnp.asarray([0.1, 0.0, 0.3]), jnp.asarray(0.08)
    for other, want in (((0.1, 0.1), np.pi / 2), ((0.2, 0.0), 0.0)):
        qq = q.at[a2 : a2 + 2].set(jnp.asarray(other))
        _, _, yaw = ls.pick_place_in_waypoint(t, tcp, jnp.asarray(0.0), width, qq, cfg)
        assert abs(np.sin(float(yaw) - want)) < 1e-5, (other, float(yaw))
    assert ls.TASKS["libero-object-07"].neighbours == ()
