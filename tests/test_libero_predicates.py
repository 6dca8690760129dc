"""LIBERO's goal predicates in JAX (``envs.tabletop.libero_predicates``): each one on hand-made
scenes on both sides of its threshold, compiled from the parsed goals of LIBERO's files,
and a batch of scenes through one jitted, vmapped check. Scenes are a few bodies: this
runs in seconds on a CPU."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.tabletop import bddl
from envs.tabletop import libero_predicates as lp

GOAL = bddl.SUITE_TASKS["libero_goal"]


def _goal(task: str, suite: str = "libero_goal") -> lp.Compiled:
    return lp.compile_goal(bddl.load(suite, task))


def _yaw(a: float) -> jnp.ndarray:
    return jnp.array([np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)])


def _scene(c: lp.Compiled, pos=None, quat=None, joints=None, touch=()):
    s = c.empty_state()
    for name, p in (pos or {}).items():
        s = s.replace(pos=s.pos.at[c.entities.index(name)].set(jnp.asarray(p, jnp.float32)))
    for name, q in (quat or {}).items():
        s = s.replace(quat=s.quat.at[c.entities.index(name)].set(q))
    for name, q in (joints or {}).items():
        s = s.replace(joints=s.joints.at[c.joints.index(name)].set(q))
    for a, b in touch:
        i, j = c.entities.index(a), c.entities.index(b)
        s = s.replace(contact=s.contact.at[i, j].set(True).at[j, i].set(True))
    return s


def test_entities_and_joints_follow_libero_s_model_order():
    c = _goal("open_the_middle_drawer_of_the_cabinet")
    assert c.entities == (
        "akita_black_bowl_1",
        "cream_cheese_1",
        "wine_bottle_1",
        "plate_1",
        "wooden_cabinet_1",
        "flat_stove_1",
        "wine_rack_1",
    )
    assert c.joints == (
        "wooden_cabinet_1/top_level",
        "wooden_cabinet_1/middle_level",
        "wooden_cabinet_1/bottom_level",
        "flat_stove_1/button",
    )


def test_open_and_close_of_a_drawer_and_of_the_cabinet():
    """WoodenCabinet: open is q < -0.14, closed is q > 0.0 (articulated_objects.py)."""
    c = _goal("open_the_middle_drawer_of_the_cabinet")
    mid = "wooden_cabinet_1/middle_level"
    assert bool(c(_scene(c, joints={mid: -0.1401})))
    assert not bool(c(_scene(c, joints={mid: -0.1399})))
    assert not bool(c(_scene(c, joints={mid: 0.0})))
    # The top drawer open does not open the middle one.
    assert not bool(c(_scene(c, joints={"wooden_cabinet_1/top_level": -0.16})))
    p = c.problem
    whole_open = lp.compile_atoms(p, [bddl.Atom("Open", ("wooden_cabinet_1",))])
    whole_closed = lp.compile_atoms(p, [bddl.Atom("Close", ("wooden_cabinet_1",))])
    drawer_closed = lp.compile_atoms(p, [bddl.Atom("Close", ("wooden_cabinet_1_top_region",))])
    shut = {f"wooden_cabinet_1/{j}_level": 0.0001 for j in ("top", "middle", "bottom")}
    assert bool(whole_closed(_scene(c, joints=shut))) and not bool(
        whole_open(_scene(c, joints=shut))
    )
    ajar = dict(shut, **{"wooden_cabinet_1/bottom_level": -0.0001})
    assert not bool(whole_closed(_scene(c, joints=ajar)))  # all must be closed
    assert bool(drawer_closed(_scene(c, joints=ajar)))  # the top one is
    one_open = dict(shut, **{"wooden_cabinet_1/bottom_level": -0.15})
    assert bool(whole_open(_scene(c, joints=one_open)))  # any one open
    assert not bool(drawer_closed(_scene(c, joints={"wooden_cabinet_1/top_level": 0.0})))


def test_turn_on_and_off_of_the_stove():
    """FlatStove: on is q >= 0.5, off is q < 0.0 (articulated_objects.py)."""
    c = _goal("turn_on_the_stove")
    assert c.atoms == (bddl.Atom("Turnon", ("flat_stove_1",)),)
    knob = "flat_stove_1/button"
    assert bool(c(_scene(c, joints={knob: 0.5})))
    assert bool(c(_scene(c, joints={knob: 2.1})))
    assert not bool(c(_scene(c, joints={knob: 0.4999})))
    off = lp.compile_atoms(c.problem, [bddl.Atom("Turnoff", ("flat_stove_1",))])
    assert bool(off(_scene(c, joints={knob: -0.0001})))
    assert not bool(off(_scene(c, joints={knob: 0.0})))


def test_on_an_object():
    """Bowl on plate: the plate's body not above the bowl's, < 0.03 m apart, touching."""
    c = _goal("put_the_bowl_on_the_plate")
    plate = np.array([0.05, -0.02, 0.07])
    touch = [("akita_black_bowl_1", "plate_1")]

    def on(dx, dz, touch=touch):
        bowl = plate + np.array([dx, 0.0, dz])
        return bool(c(_scene(c, pos={"plate_1": plate, "akita_black_bowl_1": bowl}, touch=touch)))

    assert on(0.0, 0.02) and on(0.0299, 0.0) and on(-0.0299, 0.3)
    assert not on(0.0301, 0.02)  # too far aside
    assert not on(0.0, -0.001)  # below the plate's body
    assert not on(0.0, 0.02, touch=())  # not touching
    # Cream cheese "in" the bowl is On(cream_cheese, bowl): the same predicate.
    cc = _goal("put_the_cream_cheese_in_the_bowl")
    assert cc.atoms == (bddl.Atom("On", ("cream_cheese_1", "akita_black_bowl_1")),)


def test_on_the_stove_s_cook_region():
    """SiteObject.under on flat_stove's cook_region (half 0.075, 0.075, 0.0025 at (0.15, 0, 0)):
    0.0025 - 0.005 < d_z < 0.0025 + 0.10 and |d_xy| < 0.075, and touching the stove."""
    c = _goal("put_the_bowl_on_the_stove")
    stove = np.array([-0.41, 0.21, 0.005])
    site = stove + np.array([0.15, 0.0, 0.0])
    touch = [("akita_black_bowl_1", "flat_stove_1")]

    def on(d, yaw=0.0, touch=touch, bowl_at=None):
        bowl = (site if bowl_at is None else bowl_at) + np.asarray(d)
        s = _scene(
            c,
            pos={"flat_stove_1": stove, "akita_black_bowl_1": bowl},
            quat={"flat_stove_1": _yaw(yaw)},
            touch=touch,
        )
        return bool(c(s))

    assert on([0.0, 0.0, 0.05]) and on([0.0749, -0.0749, 0.1024]) and on([0, 0, -0.0024])
    assert not on([0.0, 0.0, 0.1026]) and not on([0.0, 0.0, -0.0026])
    assert not on([0.0751, 0.0, 0.05]) and not on([0.0, -0.0751, 0.05])
    assert not on([0.0, 0.0, 0.05], touch=())
    # Turn the stove a quarter: the burner goes to (0, 0.15) of it.
    turned = stove + np.array([0.0, 0.15, 0.0])
    assert on([0.0, 0.0, 0.05], yaw=np.pi / 2, bowl_at=turned)
    assert not on([0.0, 0.0, 0.05], yaw=np.pi / 2)


def test_on_a_table_region_needs_no_contact():
    """Push the plate to the front of the stove: a TargetZone of (-0.09, 0.17, -0.01, 0.25),
    half height 0.007 at z -0.005 of the table top."""
    c = _goal("push_the_plate_to_the_front_of_the_stove")
    centre = np.array([-0.05, 0.21, -0.005])

    def on(d):
        return bool(c(_scene(c, pos={"plate_1": centre + np.asarray(d)})))

    assert on([0.0, 0.0, 0.05]) and on([0.0399, 0.0399, 0.0071]) and on([0, 0, 0.1069])
    assert not on([0.0401, 0.0, 0.05]) and not on([0.0, -0.0401, 0.05])
    assert not on([0.0, 0.0, 0.0019]) and not on([0.0, 0.0, 0.1071])


def _cabinet_site(cab, yaw, q, site):
    """World centre of a cabinet site, computed here with numpy."""
    c, s = np.cos(yaw), np.sin(yaw)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return cab + rz @ (np.asarray(site.pos) + np.array([0.0, q, 0.0]))


def test_in_the_top_drawer_moves_with_the_drawer():
    """In(bowl, top_region): strictly inside c +- |R size| with R = Rz(pi) Ry(pi/2), i.e.
    half extents (0.10224, 0.07561, 0.02993) in world axes, the floor 0.01 lower."""
    c = _goal("open_the_top_drawer_and_put_the_bowl_inside")
    cab, yaw, q = np.array([0.03, -0.24, 0.005]), np.pi, -0.15
    site = lp.SITES[("wooden_cabinet", "top_region")]
    centre = _cabinet_site(cab, yaw, q, site)
    drawer = "wooden_cabinet_1/top_level"

    def inside(d, q=q):
        s = _scene(
            c,
            pos={"wooden_cabinet_1": cab, "akita_black_bowl_1": centre + np.asarray(d)},
            quat={"wooden_cabinet_1": _yaw(yaw)},
            joints={drawer: q},
        )
        return bool(c(s))

    assert inside([0.0, 0.0, 0.0])
    assert inside([0.1022, 0.0756, 0.0299]) and not inside([0.1023, 0.0, 0.0])
    assert not inside([0.0, 0.0757, 0.0]) and not inside([0.0, 0.0, 0.02994])
    assert inside([0.0, 0.0, -0.02993 - 0.0099]) and not inside([0.0, 0.0, -0.02993 - 0.0101])
    # The same place with the drawer shut (0.15 m back) is outside it.
    assert not inside([0.0, 0.0, 0.0], q=0.0)


def test_on_the_wine_rack_uses_libero_s_rotation_of_the_offset():
    """SiteObject.under multiplies the offset by the site's rotation R (not R^T); the rack's
    top_region is tilted about x, so the two differ: a point inside by LIBERO's rule and
    outside by the other must count as on."""
    c = _goal("put_the_wine_bottle_on_the_rack")
    rack = np.array([-0.26, -0.26, 0.005])
    site = lp.SITES[("wine_rack", "top_region")]
    w, x = site.quat[0], site.quat[1]
    rx = np.array(
        [[1, 0, 0], [0, 1 - 2 * x * x, -2 * w * x], [0, 2 * w * x, 1 - 2 * x * x]]
    )  # the site's rotation; the rack itself unturned
    centre = rack + np.asarray(site.pos)
    size = np.asarray(site.size)

    def libero_rule(d):
        e = rx @ d
        return size[2] - 0.005 < e[2] < size[2] + 0.10 and np.all(np.abs(e[:2]) < size[:2])

    def transposed_rule(d):
        e = rx.T @ d
        return size[2] - 0.005 < e[2] < size[2] + 0.10 and np.all(np.abs(e[:2]) < size[:2])

    touch = [("wine_bottle_1", "wine_rack_1")]
    found = 0
    rng = np.random.default_rng(0)
    for d in rng.uniform([-0.05, -0.1, -0.1], [0.05, 0.1, 0.1], size=(400, 3)):
        s = _scene(c, pos={"wine_rack_1": rack, "wine_bottle_1": centre + d}, touch=touch)
        assert bool(c(s)) == libero_rule(d)
        found += libero_rule(d) and not transposed_rule(d)
    assert found > 5
    d = np.array([0.0, 0.0, 0.05])
    s = _scene(c, pos={"wine_rack_1": rack, "wine_bottle_1": centre + rx.T @ d})
    assert libero_rule(rx.T @ d) and not bool(c(s))  # on, but not touching the rack


def test_in_the_basket_from_a_libero_initial_state():
    """LIBERO's first initial state of the milk task (init_files/libero_object/
    pick_up_the_milk_and_place_it_in_the_basket.pruned_init, state 0: milk_1 at
    (-0.117161, -0.244297, 0.035), basket_1 at (0.011157, 0.269, 0.035) turned 90 deg, in
    LIBERO's world; the floor workspace is at z -0.035): not done; the milk set in the
    basket: done."""
    c = _goal(bddl.SUITE_TASKS["libero_object"][7], suite="libero_object")
    off = np.array(lp.WORKSPACE_OFFSET["floor"])
    milk = np.array([-0.117161, -0.244297, 0.035]) - off
    basket = np.array([0.011157, 0.269, 0.035]) - off
    quat = {"basket_1": jnp.array([0.707107, 0.0, 0.0, 0.707107])}
    assert not bool(c(_scene(c, pos={"milk_1": milk, "basket_1": basket}, quat=quat)))
    # contain_region: centre 0.07185 above the basket's body, half height 0.06949, half
    # side 0.06108; the floor 0.01 lower.
    top = 0.07185 + 0.06949
    bottom = 0.07185 - 0.06949 - 0.01
    for d, want in [
        ([0.0, 0.0, 0.07], True),
        ([0.061, -0.061, top - 0.001], True),
        ([0.0, 0.0, bottom + 0.0005], True),
        ([0.0, 0.0, bottom - 0.0005], False),
        ([0.0612, 0.0, 0.07], False),
        ([0.0, 0.0, top + 0.001], False),
    ]:
        s = _scene(c, pos={"milk_1": basket + np.asarray(d), "basket_1": basket}, quat=quat)
        assert bool(c(s)) == want, d


def test_resting_contact():
    pos = jnp.array([[0.0, 0.0, 0.05], [0.01, 0.0, 0.13], [0.5, 0.0, 0.13], [0.0, 0.0, 0.2]])
    bottom = jnp.array([-0.05, -0.03, -0.03, -0.01])
    top = jnp.array([0.05, 0.03, 0.03, 0.01])
    radius = jnp.full((4,), 0.04)
    t = np.asarray(lp.resting_contact(pos, bottom, top, radius, tol=0.01))
    # 1 rests on 0 (bottom 0.10 on top 0.10); 2 is as high but 0.5 m away; 3's bottom
    # (0.19) is 0.03 above 1's top (0.16): apart.
    assert t[0, 1] and t[1, 0]
    assert not t[0, 2] and not t[1, 3] and not t[0, 3] and not t[1, 2]
    assert not t.diagonal().any() and (t == t.T).all()
    near = pos.at[3, 2].set(0.169)  # 3's bottom 0.159, 1's top 0.16: within 1 cm
    assert bool(lp.resting_contact(near, bottom, top, radius)[1, 3])


def test_batched_jitted_goal_check_matches_one_by_one():
    c = _goal("put_the_bowl_on_the_stove")
    stove = np.array([-0.41, 0.21, 0.005])
    site = stove + np.array([0.15, 0.0, 0.0])
    heights = [0.05, 0.2, -0.01, 0.1, 0.001]
    scenes = [
        _scene(
            c,
            pos={"flat_stove_1": stove, "akita_black_bowl_1": site + np.array([0.0, 0.0, h])},
            touch=[("akita_black_bowl_1", "flat_stove_1")],
        )
        for h in heights
    ]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *scenes)
    got = np.asarray(jax.jit(c.__call__)(batch))
    assert got.shape == (5,) and got.dtype == bool
    assert got.tolist() == [bool(c(s)) for s in scenes] == [True, False, False, True, True]
    assert np.asarray(c.each(batch)).shape == (5, 1)
    # Two batch axes.
    grid = jax.tree.map(lambda x: x.reshape((5, 1) + x.shape[1:]), batch)
    assert np.asarray(c(grid)).shape == (5, 1)


@pytest.mark.parametrize("suite", bddl.SUITES)
def test_every_goal_compiles_and_is_false_on_a_spread_out_scene(suite):
    for p in bddl.load_suite(suite):
        c = lp.compile_goal(p)
        s = c.empty_state()
        # Every body 1 m from the next, none touching, joints at 0 (drawers closed, knob
        # off): no goal of the 30 holds.
        s = s.replace(pos=s.pos.at[:, 0].set(jnp.arange(len(c.entities), dtype=jnp.float32)))
        assert not bool(c(s)), p.task


def test_task_kinds_and_the_table_in_docs():
    kinds = {(s, i): lp.task_kind(p) for s in bddl.SUITES for i, p in enumerate(bddl.load_suite(s))}
    assert all(kinds[("libero_spatial", i)] == "pick-place-on" for i in range(10))
    assert all(kinds[("libero_object", i)] == "pick-place-in" for i in range(10))
    assert [kinds[("libero_goal", i)] for i in range(10)] == [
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
    ]
    goal = bddl.load_suite("libero_goal")
    assert lp.goal_fixtures(goal[1]) == ("flat_stove_1",)
    assert lp.goal_fixtures(goal[5]) == ("main_table",)
    assert lp.goal_fixtures(goal[6]) == ("akita_black_bowl_1",)
    table = lp.tasks_markdown()
    assert table.count("\n") == 32
    # docs/libero.md holds this table with the experts' column:
    # tests/test_libero_scene.py checks it (regenerate: python -m envs.tabletop.libero_env --table).
