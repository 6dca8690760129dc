"""LIBERO-Goal built from its files (``envs.tabletop.libero_scene``): the one scene of its
ten tasks (the cabinet with its three sliding drawers, the stove with its turning knob,
the wine rack, the plate that is pushed, the bowl, the cream cheese and the wine
bottle) and its collision, every goal on hand-made states on both sides of LIBERO's
thresholds, the MJX scene at rest with the drawer and the knob moved by hand, and,
slow, the experts.

One module fixture builds "open the top drawer and put the bowl inside" (no rendering)
and compiles its batched reset and step once; another compiles the experts' rollouts
once per scene (``le.scene_groups``: four programs for the ten tasks).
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
from envs.tabletop.env import Tabletop, build_mj_model

SUITE = ls.SUITES["libero_goal"]
DRAWER = "libero-goal-03"  # open the top drawer and put the bowl inside
KINDS = (
    "open",
    "pick-place-on",
    "pick-place-on",
    "open+pick-place-in",
    "pick-place-on",
    "push",
    "pick-place-on",
    "turn-on",
    "pick-place-on",
    "pick-place-on",
)
HANDLES = {
    "top_level": "wooden_cabinet_1_handle",
    "middle_level": "wooden_cabinet_1_middle_handle",
    "bottom_level": "wooden_cabinet_1_bottom_handle",
    "button": "flat_stove_1_knob_bar",
}


@pytest.fixture(scope="module")
def drawer():
    return libero_sim(DRAWER, seed=2)


def _task(i: int) -> ls.LiberoTask:
    return SUITE[i]


def _q0(t: ls.LiberoTask, seed: int = 0) -> jax.Array:
    return t.layout_qpos(t.sample_layout(jax.random.PRNGKey(seed)))


def _set_joint(t, q, name, value):
    i = t.container if t.goal_joint == name else t.entities.index("wooden_cabinet_1")
    if name == "button":
        i = t.entities.index("flat_stove_1")
    return q.at[t.q_index[i] + 3 + t.moving_joints(i).index(name)].set(value)


def _put(t, q, dxy=(0.0, 0.0), dz=0.0):
    """``q`` with the goal's object resting where it goes (``container_floor``) + ``dxy``,
    ``dz`` above."""
    a = t.q_index[t.target]
    top = t.container_floor(q)
    xy = top[:2] + jnp.asarray(dxy)
    return q.at[a : a + 2].set(xy).at[a + 2].set(top[2] + t.shapes[t.target].half[2] + dz)


# -- the scene -----------------------------------------------------------------------------


def test_every_goal_task_builds_registered_and_collides_as_documented():
    assert [t.index for t in SUITE] == list(range(10))
    for t, problem in zip(SUITE, bddl.load_suite("libero_goal"), strict=True):
        t.validate()
        assert t.problem == problem and t.instruction == problem.benchmark_language
        assert t.name == f"libero-goal-{t.index:02d}" and tasks.make_task(t.name) is t
        assert t.name not in boxplace.TASKS
        assert t.task_kind == KINDS[t.index]
        m = build_mj_model(t)
        # Bowl, cream cheese, bottle on free joints; the plate on slides; cabinet x, y,
        # yaw and three drawers; stove x, y, yaw and the knob; the rack x, y, yaw.
        assert m.nq == robot.NQ + t.nq == robot.NQ + 3 * 7 + 2 + 6 + 4 + 3
        for j in ("top_level", "middle_level", "bottom_level"):
            jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"wooden_cabinet_1_{j}")
            np.testing.assert_allclose(m.jnt_range[jid], (-0.16, 0.01))
            assert m.jnt_type[jid] == mujoco.mjtJoint.mjJNT_SLIDE
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "flat_stove_1_button")
        np.testing.assert_allclose(m.jnt_range[jid], (-0.005, 2.1))
        assert m.jnt_type[jid] == mujoco.mjtJoint.mjJNT_HINGE
        pairs = colliding_pairs(m)

        def touch(a, b, pairs=pairs):
            return (a, b) in pairs or (b, a) in pairs

        pads = robot.COLLISION_GEOMS
        # The plate is pushed: it touches the gripper and the objects, not the table.
        assert all(touch("plate_1", g) for g in pads) and not touch("plate_1", "table")
        assert touch("plate_1", "akita_black_bowl_1") and touch("plate_1", "wine_bottle_1")
        # The bowl's hidden surface holds the cream cheese (task 6) and the bottle.
        assert touch("akita_black_bowl_1_surface", "cream_cheese_1")
        assert not touch("akita_black_bowl_1_surface", "akita_black_bowl_1")
        # The rack's shelf, the cabinet's top and drawer floor, the burner hold objects.
        for s in ("wine_rack_1_shelf", "wooden_cabinet_1_top", "flat_stove_1_burner"):
            assert touch(s, "wine_bottle_1") and touch(s, "akita_black_bowl_1")
            assert not any(touch(s, g) for g in pads)
        # Only the handle (or knob bar) that the goal moves touches the gripper.
        for joint, geom in HANDLES.items():
            assert all(touch(geom, g) for g in pads) == (t.goal_joint == joint), (t.name, geom)
    env = registry.make("libero-goal-07", render=False)
    assert env.instruction == "turn on the stove"
    assert env.config.episode_steps == 260


def test_libero_spatial_scene_keeps_its_joints():
    """LIBERO-Spatial's cabinet moves only its top drawer and its knob is fixed, as
    before LIBERO-Goal's fixtures were built (its coordinates are unchanged)."""
    t = ls.TASKS["libero-spatial-04"]
    cab = t.entities.index("wooden_cabinet_1")
    assert t.moving_joints(cab) == ("top_level",)
    assert t.moving_joints(t.entities.index("flat_stove_1")) == ()
    m = build_mj_model(t)
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "wooden_cabinet_1_middle_level") == -1
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "flat_stove_1_button") == -1


def test_goal_scene_starts_closed_off_and_in_libero_s_regions():
    """Every drawer shut and the knob off at reset (no init atom opens or turns them),
    every object at the sampler's x, y resting on the table, no goal met."""
    for t in SUITE:
        for seed in range(3):
            place = t.sample_layout(jax.random.PRNGKey(seed))
            q = t.layout_qpos(place)
            np.testing.assert_array_equal(np.asarray(t.joints(q)), 0.0)
            assert not bool(t.goal_met(q)), (t.name, seed)
            pos = np.asarray(t.scene_state(q).pos)
            np.testing.assert_allclose(pos[:, :2], np.asarray(place.pos[:, :2]), atol=1e-6)


# -- goals on hand-made states ------------------------------------------------------------


def test_open_the_middle_drawer_on_both_sides_of_libero_s_threshold():
    """LIBERO's ``Open(wooden_cabinet_1_middle_region)``: the middle slide below -0.14;
    the top or bottom drawer open does not count."""
    t = _task(0)
    q = _q0(t)
    assert bool(t.goal_met(_set_joint(t, q, "middle_level", -0.145)))
    assert not bool(t.goal_met(_set_joint(t, q, "middle_level", -0.135)))
    assert not bool(t.goal_met(_set_joint(t, q, "top_level", -0.16)))
    assert not bool(t.goal_met(_set_joint(t, q, "bottom_level", -0.16)))


def test_turn_on_the_stove_on_both_sides_of_libero_s_threshold():
    """LIBERO's ``Turnon(flat_stove_1)``: the knob at 0.5 rad or more."""
    t = _task(7)
    q = _q0(t)
    assert bool(t.goal_met(_set_joint(t, q, "button", 0.5)))
    assert bool(t.goal_met(_set_joint(t, q, "button", 1.2)))
    assert not bool(t.goal_met(_set_joint(t, q, "button", 0.49)))
    art = lp.ARTICULATIONS["flat_stove"]
    assert bool(lp.turned_off("flat_stove", jnp.asarray(-0.001))) and not bool(
        lp.turned_off("flat_stove", jnp.asarray(0.001))
    )
    assert art.limits == (-0.005, 2.1)


@pytest.mark.parametrize(
    ("index", "off"),
    [
        (1, 0.074),  # the bowl on the burner's cook_region (half side 0.075)
        (2, 0.124),  # the bottle on the cabinet's top_side (half x 0.125)
        (4, 0.124),
        (8, 0.029),  # the bowl on the plate: centres under 0.03 apart
        (6, 0.029),  # the cream cheese on the bowl
        (9, 0.099),  # the bottle on the wine rack's slot (half x 0.101)
    ],
)
def test_put_on_goals_on_both_sides_of_libero_s_thresholds(index, off):
    """Resting where it goes holds, and still holds ``off`` from the centre along x of
    the site (or across the plate / bowl); 1.5 cm above it (no contact), or 1 cm past
    ``off`` + 1.5 cm, it does not; lifted 6 cm (a site's ``under`` reaches 10 cm up,
    but contact ends) neither."""
    t = _task(index)
    q = _q0(t)
    assert not bool(t.goal_met(q))
    assert bool(t.goal_met(_put(t, q)))
    assert bool(t.goal_met(_put(t, q, dz=0.003)))
    assert not bool(t.goal_met(_put(t, q, dz=0.015)))
    assert not bool(t.goal_met(_put(t, q, dz=0.06)))
    cont = t.container
    axis = np.zeros(2)
    if t.kind(cont) == "fixture":
        yaw = float(q[t.q_index[cont] + 2])
        axis = np.asarray([np.cos(yaw), np.sin(yaw)])
        x0 = ls.PLACE_XY.get((t.categories[cont], t.goal_site))
        site = lp.SITES[(t.categories[cont], t.goal_site)]
        # the place point's offset from the site's centre, along the site's x
        base = 0.0 if x0 is None else x0[0] - site.pos[0]
        dx = off - base
    else:
        axis, dx = np.asarray([1.0, 0.0]), off
    if t.categories[cont] in ("wooden_cabinet", "flat_stove", "wine_rack"):
        # The surface part reaches the site's edge, so the site's rule, not our
        # contact, decides at ``off``.
        part = next(
            p
            for p in ls.FIXTURE_PARTS[t.categories[cont]]
            if p.surface and p.name in t.object_geoms()[1]
        )
        assert part.half[0] >= off - 1e-3
    assert bool(t.goal_met(_put(t, q, tuple(axis * dx))))
    assert not bool(t.goal_met(_put(t, q, tuple(axis * (dx + 0.015)))))


def test_wine_rack_goal_reads_libero_s_tilted_site():
    """``On(wine_bottle_1, wine_rack_1_top_region)`` on the site's own rule, LIBERO's
    ``d = R (p - c)`` with R the site's tilted frame turned by the rack's yaw of pi: the
    upright bottle's centre on our shelf lies inside, 2.5 cm lower it lies below the
    site's slab (|d_y| > 0.022); a numpy reference of the same rule agrees."""
    t = _task(9)
    q = _put(t, _q0(t))
    s = t.scene_state(q)
    rack, bottle = t.entities.index("wine_rack_1"), t.entities.index("wine_bottle_1")
    site = lp.SITES[("wine_rack", "top_region")]
    rs = np.asarray(lp.quat_to_mat(jnp.asarray(site.quat)))
    rr = np.asarray(lp.quat_to_mat(s.quat[rack]))
    c = np.asarray(s.pos[rack]) + rr @ np.asarray(site.pos)
    for dz, want in ((0.0, True), (0.015, True), (-0.03, False), (0.03, False)):
        p = np.asarray(s.pos[bottle]) + np.asarray([0.0, 0.0, dz])
        d = (rr @ rs) @ (p - c)
        ref = site.size[2] - 0.005 < d[2] < site.size[2] + 0.10 and all(
            abs(d[:2]) < np.asarray(site.size[:2])
        )
        assert ref == want, (dz, d)
        got = lp.under(jnp.asarray(c), jnp.asarray(rr @ rs), jnp.asarray(site.size), jnp.asarray(p))
        assert bool(got) == want
    assert bool(s.contact[rack, bottle]) and bool(t.goal_met(q))


def test_bowl_in_the_top_drawer_only_once_the_drawer_is_open():
    """``In(akita_black_bowl_1, wooden_cabinet_1_top_region)``: the bowl on the open
    drawer's floor holds (the site rides the drawer's slide); with the drawer shut the
    same point of the world is outside the site (the site went back into the cabinet);
    20 cm above the floor, outside the site's box."""
    t = _task(3)
    q = _set_joint(t, _q0(t), "top_level", -0.155)
    on = _put(t, q)
    assert bool(t.goal_met(on)) and bool(t.goal_met(_put(t, q, dz=0.015)))
    assert not bool(t.goal_met(_set_joint(t, on, "top_level", 0.0)))
    assert not bool(t.goal_met(_put(t, q, dz=0.2)))


def test_push_the_plate_on_both_sides_of_the_region():
    """``On(plate_1, main_table_stove_front_region)``: a table region (LIBERO's
    ``TargetZone``, half sides 0.04 m): the plate's root 0.035 m off its centre holds,
    0.045 m off does not."""
    t = _task(5)
    q = _q0(t)
    a = t.q_index[t.target]
    c = jnp.asarray(t.zone_centre())
    assert not bool(t.goal_met(q))
    for d, want in ((0.0, True), (0.035, True), (-0.035, True), (0.045, False), (-0.045, False)):
        for axis in (0, 1):
            qq = q.at[a : a + 2].set(c.at[axis].add(d))
            assert bool(t.goal_met(qq)) == want, (d, axis)


def test_goals_are_jit_able_over_batched_states():
    """Every goal, jitted and mapped over a batch of placements, matches the unbatched
    value (false at reset, true once solved for the placed ones)."""
    for i in (0, 3, 5, 7, 9):
        t = _task(i)
        keys = jax.random.split(jax.random.PRNGKey(4), 3)
        qs = jax.vmap(lambda k, t=t: t.layout_qpos(t.sample_layout(k)))(keys)
        if t.goal_joint is not None and "pick" not in t.task_kind:
            solved = jax.vmap(
                lambda q, t=t: _set_joint(t, q, t.goal_joint, ls.GOAL_JOINT_Q[t.goal_joint])
            )(qs)
        elif t.task_kind == "push":
            a = t.q_index[t.target]
            solved = qs.at[:, a : a + 2].set(jnp.asarray(t.zone_centre()))
        else:
            if t.goal_joint is not None:
                qs = jax.vmap(lambda q, t=t: _set_joint(t, q, t.goal_joint, -0.155))(qs)
            solved = jax.vmap(lambda q, t=t: _put(t, q))(qs)
        f = jax.jit(jax.vmap(t.goal_met))
        assert np.asarray(f(solved)).tolist() == [True] * 3, t.name
        assert np.asarray(f(qs)).tolist() == [False] * 3, t.name


# -- the MJX scene ------------------------------------------------------------------------


def test_goal_scene_rests_and_its_drawer_and_knob_hold_where_set(drawer):
    """Half a second with the arm held: the objects stay put, the drawers shut, the knob
    off; the top drawer set open by hand stays open (LIBERO's damping, no spring) and
    the bowl then put on its floor stays in it: LIBERO's goal."""
    env, reset, step, keys = drawer
    task = env.task
    state = reset(keys)
    q0 = state.pipeline_state.qpos[:, robot.NQ :]
    held = state
    for _ in range(10):
        held = step(held, hold_actions(len(keys)))
    q1 = held.pipeline_state.qpos[:, robot.NQ :]
    pos0 = np.asarray(jax.vmap(task.entity_pos)(q0))
    pos1 = np.asarray(jax.vmap(task.entity_pos)(q1))
    assert np.abs(pos1 - pos0).max() < 3e-3
    np.testing.assert_allclose(np.asarray(jax.vmap(task.joints)(q1)), 0.0, atol=1e-3)
    assert float(np.asarray(held.metrics["success"]).max()) == 0.0
    opened = jax.vmap(lambda q: _put(task, _set_joint(task, q, "top_level", -0.155), dz=0.002))(q0)
    data = state.pipeline_state.replace(
        qpos=state.pipeline_state.qpos.at[:, robot.NQ :].set(opened)
    )
    placed = state.replace(pipeline_state=data, done=jnp.zeros_like(state.done))
    for _ in range(10):
        placed = step(placed, hold_actions(len(keys)))
    q2 = placed.pipeline_state.qpos[:, robot.NQ :]
    j = np.asarray(jax.vmap(lambda q: task.joint_q(q, task.container, "top_level"))(q2))
    np.testing.assert_allclose(j, -0.155, atol=2e-3)
    assert np.asarray(placed.metrics["success"]).tolist() == [1.0] * len(keys)


# -- the experts ---------------------------------------------------------------------------


def _solved(t: ls.LiberoTask, q: jax.Array) -> jax.Array:
    """``q`` with task ``t``'s goal met by hand (the joint driven, the plate pushed onto
    its region, or the object put where it goes)."""
    if t.goal_joint is not None and "pick" not in t.task_kind:
        return _set_joint(t, q, t.goal_joint, ls.GOAL_JOINT_Q[t.goal_joint])
    if t.task_kind == "push":
        a = t.q_index[t.target]
        return q.at[a : a + 2].set(jnp.asarray(t.zone_centre()))
    if t.goal_joint is not None:
        q = _set_joint(t, q, t.goal_joint, -0.155)
    return _put(t, q)


def test_goals_of_one_scene_share_a_program_each_with_its_own_goal():
    """The seven goals that move no joint build one MJCF and placement (``scene_key``),
    so their experts share one compiled rollout; in it, ``_as_member`` gives each task's
    success, reward, done and poses as that task's own env does (``Tabletop._finish``),
    on a state that meets that task's goal (success), on one that meets the next task's
    goal, and at reset."""
    groups = le.scene_groups([t.name for t in SUITE])
    shared = tuple(f"libero-goal-{i:02d}" for i in (1, 2, 4, 5, 6, 8, 9))
    assert groups == [("libero-goal-00",), shared, ("libero-goal-03",), ("libero-goal-07",)]
    members = tuple(ls.TASKS[n] for n in shared)
    envs = [Tabletop(le.LiberoConfig(task=n, render=False)) for n in shared]
    state = jax.jit(envs[0].reset)(jax.random.PRNGKey(1))
    zero = jnp.zeros_like(state.done)
    as_member = jax.jit(lambda s, i: le._as_member(envs[0], s, zero, i, members))
    q0 = envs[0].task_q(state.pipeline_state.qpos)
    n = len(members)
    for i, t in enumerate(members):
        solved = _solved(t, q0)
        for j, q in ((i, solved), ((i + 1) % n, solved), (i, q0)):
            data = state.pipeline_state.replace(
                qpos=state.pipeline_state.qpos.at[robot.NQ :].set(q)
            )
            got = as_member(state.replace(pipeline_state=data), j)
            want = envs[j]._finish(data, dict(state.info), done=zero)
            assert float(got.metrics["success"]) == float(j == i and q is solved), (t.name, j)
            for a, b in ((got.metrics, want.metrics), (got.info, want.info)):
                assert a.keys() == b.keys()
                jax.tree.map(np.testing.assert_array_equal, a, b)
            assert float(got.reward) == float(want.reward) and float(got.done) == float(want.done)


@pytest.fixture(scope="module")
def goal_programs():
    """``goal_programs(name)``: the compiled expert rollout of ``name``'s scene
    (``le.compile_experts``, 4 episodes a batch), compiled once for every task of it."""
    groups = le.scene_groups([t.name for t in SUITE])
    compiled: dict[tuple[str, ...], le.ExpertPrograms] = {}

    def get(name: str) -> le.ExpertPrograms:
        group = next(g for g in groups if name in g)
        if group not in compiled:
            compiled[group] = le.compile_experts(group, 4)
        return compiled[group]

    return get


@pytest.mark.slow
@pytest.mark.parametrize("index", range(10))
def test_expert_solves_each_goal_task(index, goal_programs):
    """Each kind's expert (open, turn on, push, pick-and-place onto the burner, the
    cabinet's top, the plate, the bowl, the wine rack, open then place in the drawer):
    at least 3 of 4 episodes (seed 3; the measured rates are in docs/libero.md). The
    seven goals of one scene run in their shared program (``le.scene_groups``)."""
    name = SUITE[index].name
    r = le.run_expert(goal_programs(name), episodes=4, seed=3, name=name)
    assert r["task"] == name and r["successes"] >= 3, r
