"""LIBERO's initial-state sampler in JAX (``envs.tabletop.libero_placement``): placements lie
where LIBERO's samplers put them, cover LIBERO's own initial states, never overlap by
LIBERO's test, fixtures turn within their yaw ranges, and init atoms set the joints.
The ten tasks of LIBERO-Spatial, two more of the 30 and two made-up ones, 1,024 scenes
each, 16 tries: CPU seconds."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from envs.tabletop import bddl
from envs.tabletop import libero_placement as pl
from envs.tabletop import libero_predicates as lp

SCENES, TRIES = 1024, 16

# LIBERO's 50 initial states per task (hf-libero 0.1.6, libero/libero/init_files/<suite>/
# <task>.pruned_init: a torch-saved array of MuJoCo states, qpos after the time; the
# robot's 9, then each object's free joint in file order): each object's box of
# positions, less the workspace offset, (min xyz, max xyz), rounded to 0.1 mm.
LIBERO_BOXES = {
    ("libero_spatial", 3): {
        "akita_black_bowl_1": ((0.0551, 0.0151, 0.18), (0.0838, 0.0449, 0.18)),
        "akita_black_bowl_2": ((-0.021, -0.3119, 0.3315), (0.0614, -0.255, 0.3315)),
        "cookies_1": ((0.0551, 0.0151, 0.07), (0.0838, 0.0449, 0.07)),
        "glazed_rim_porcelain_ramekin_1": ((-0.2148, 0.1851, 0.07), (-0.1851, 0.2144, 0.07)),
        "plate_1": ((0.0458, 0.1854, 0.07), (0.0746, 0.2134, 0.07)),
    },
    ("libero_spatial", 4): {
        "akita_black_bowl_1": ((0.0768, -0.1608, 0.2506), (0.1012, -0.1243, 0.2506)),
        "akita_black_bowl_2": ((-0.0204, -0.3092, 0.3315), (0.0617, -0.2522, 0.3315)),
        "cookies_1": ((0.0557, 0.0151, 0.07), (0.0846, 0.0449, 0.07)),
        "glazed_rim_porcelain_ramekin_1": ((-0.2143, 0.1858, 0.07), (-0.1868, 0.2143, 0.07)),
        "plate_1": ((0.0455, 0.1851, 0.07), (0.0748, 0.2145, 0.07)),
    },
    ("libero_object", 7): {
        "milk_1": ((-0.1249, -0.2448, 0.07), (-0.115, -0.2351, 0.07)),
        "basket_1": ((-0.0147, 0.2467, 0.07), (0.0147, 0.2732, 0.07)),
        "cream_cheese_1": ((0.0453, -0.1049, 0.035), (0.055, -0.096, 0.035)),
        "tomato_sauce_1": ((-0.15, 0.06, 0.07), (-0.15, 0.06, 0.07)),
        "butter_1": ((0.095, -0.2048, 0.03), (0.1042, -0.1954, 0.03)),
        "orange_juice_1": ((0.15, 0.03, 0.07), (0.15, 0.03, 0.07)),
        "chocolate_pudding_1": ((-0.2, -0.08, 0.07), (-0.2, -0.08, 0.07)),
    },
    ("libero_goal", 0): {
        "akita_black_bowl_1": ((-0.1038, -0.0149, 0.07), (-0.0751, 0.0149, 0.07)),
        "cream_cheese_1": ((-0.0691, 0.1104, 0.035), (-0.03, 0.1482, 0.035)),
        "wine_bottle_1": ((-0.2148, -0.0638, 0.07), (-0.185, -0.0352, 0.07)),
        "plate_1": ((0.0352, -0.0344, 0.07), (0.0623, -0.005, 0.07)),
    },
    # The rest of LIBERO-Spatial (after the four above, whose seeds are 0 .. 3).
    ("libero_spatial", 0): {
        "akita_black_bowl_1": ((-0.0644, 0.1855, 0.07), (-0.0354, 0.2148, 0.07)),
        "akita_black_bowl_2": ((-0.193, 0.306, 0.07), (-0.1659, 0.3349, 0.07)),
        "cookies_1": ((0.055, 0.0157, 0.07), (0.0849, 0.0416, 0.07)),
        "glazed_rim_porcelain_ramekin_1": ((-0.2147, 0.185, 0.07), (-0.1855, 0.2129, 0.07)),
        "plate_1": ((0.0461, 0.185, 0.07), (0.0749, 0.2131, 0.07)),
    },
    ("libero_spatial", 1): {
        "akita_black_bowl_1": ((-0.1949, 0.3062, 0.07), (-0.1651, 0.3349, 0.07)),
        "akita_black_bowl_2": ((0.116, -0.085, 0.07), (0.1446, -0.0552, 0.07)),
        "cookies_1": ((0.0558, 0.0159, 0.07), (0.0849, 0.0445, 0.07)),
        "glazed_rim_porcelain_ramekin_1": ((-0.2146, 0.1854, 0.07), (-0.1856, 0.215, 0.07)),
        "plate_1": ((0.045, 0.1851, 0.07), (0.0748, 0.2131, 0.07)),
    },
    ("libero_spatial", 2): {
        "akita_black_bowl_1": ((-0.075, -0.0149, 0.07), (-0.075, 0.015, 0.07)),
        "akita_black_bowl_2": ((-0.0032, 0.295, 0.07), (0.0241, 0.3247, 0.07)),
        "cookies_1": ((0.0554, 0.0152, 0.07), (0.0842, 0.0448, 0.07)),
        "glazed_rim_porcelain_ramekin_1": ((-0.213, 0.186, 0.07), (-0.1854, 0.2145, 0.07)),
        "plate_1": ((0.0454, 0.1869, 0.07), (0.0743, 0.2125, 0.07)),
    },
    ("libero_spatial", 5): {
        "akita_black_bowl_1": ((-0.2149, 0.1852, 0.18), (-0.1855, 0.2147, 0.18)),
        "akita_black_bowl_2": ((0.0568, 0.0151, 0.18), (0.0843, 0.0446, 0.18)),
        "cookies_1": ((0.0568, 0.0151, 0.07), (0.0843, 0.0446, 0.07)),
        "glazed_rim_porcelain_ramekin_1": ((-0.2149, 0.1852, 0.07), (-0.1855, 0.2147, 0.07)),
        "plate_1": ((0.0452, 0.185, 0.07), (0.0741, 0.2148, 0.07)),
    },
    ("libero_spatial", 6): {
        "akita_black_bowl_1": ((0.1153, -0.0843, 0.07), (0.1436, -0.0553, 0.07)),
        "akita_black_bowl_2": ((-0.2805, -0.1593, 0.11), (-0.2396, -0.1213, 0.11)),
        "cookies_1": ((0.0552, 0.015, 0.07), (0.0834, 0.0448, 0.07)),
        "glazed_rim_porcelain_ramekin_1": ((-0.2146, 0.1858, 0.07), (-0.1852, 0.2145, 0.07)),
        "plate_1": ((0.0457, 0.1852, 0.07), (0.0747, 0.2147, 0.07)),
    },
    ("libero_spatial", 7): {
        "akita_black_bowl_1": ((-0.2781, -0.1586, 0.11), (-0.2394, -0.119, 0.11)),
        "akita_black_bowl_2": ((-0.0235, -0.3109, 0.3315), (0.0554, -0.2542, 0.3315)),
        "cookies_1": ((0.0563, 0.0155, 0.07), (0.0849, 0.0441, 0.07)),
        "glazed_rim_porcelain_ramekin_1": ((-0.2149, 0.1863, 0.07), (-0.1853, 0.215, 0.07)),
        "plate_1": ((0.0451, 0.1853, 0.07), (0.0748, 0.2148, 0.07)),
    },
    ("libero_spatial", 8): {
        "akita_black_bowl_1": ((-0.0049, 0.2961, 0.07), (0.0242, 0.3236, 0.07)),
        "akita_black_bowl_2": ((-0.1939, 0.305, 0.07), (-0.1655, 0.3349, 0.07)),
        "cookies_1": ((0.055, 0.0154, 0.07), (0.0845, 0.0448, 0.07)),
        "glazed_rim_porcelain_ramekin_1": ((-0.2143, 0.1851, 0.07), (-0.1852, 0.2146, 0.07)),
        "plate_1": ((0.0452, 0.1854, 0.07), (0.0749, 0.2138, 0.07)),
    },
    ("libero_spatial", 9): {
        "akita_black_bowl_1": ((-0.0249, -0.3081, 0.3315), (0.0614, -0.2566, 0.3315)),
        "akita_black_bowl_2": ((-0.2758, -0.1579, 0.11), (-0.2386, -0.1246, 0.11)),
        "cookies_1": ((0.0559, 0.0153, 0.07), (0.085, 0.0449, 0.07)),
        "glazed_rim_porcelain_ramekin_1": ((-0.2148, 0.1855, 0.07), (-0.1852, 0.2147, 0.07)),
        "plate_1": ((0.0453, 0.1854, 0.07), (0.075, 0.2147, 0.07)),
    },
}
# The same files' first state's orientations (w, x, y, z).
LIBERO_QUATS = {"milk_1": (0.5, 0.5, 0.5, 0.5), "basket_1": (0.7071, 0.0, 0.0, 0.7071)}
LIBERO_QUATS |= {"cream_cheese_1": (0.0, 0.0, 0.0, 1.0), "tomato_sauce_1": (0, 0, 0.7071, 0.7071)}


def _draw(problem: bddl.Problem, seed: int = 0):
    plan = pl.make_plan(problem)
    f = jax.jit(jax.vmap(lambda k: pl.sample(plan, k, TRIES)))
    out = f(jax.random.split(jax.random.PRNGKey(seed), SCENES))
    return plan, jax.tree.map(np.asarray, out)


@pytest.fixture(scope="module")
def drawn():
    return {
        key: _draw(bddl.load(key[0], bddl.SUITE_TASKS[key[0]][key[1]]), seed=i)
        for i, key in enumerate(LIBERO_BOXES)
    }


def test_placements_cover_libero_s_initial_states_and_no_more(drawn):
    for key, boxes in LIBERO_BOXES.items():
        plan, out = drawn[key]
        assert out.ok.all(), key
        for name, (lo, hi) in boxes.items():
            p = out.pos[:, plan.entities.index(name)]
            lo, hi = np.asarray(lo), np.asarray(hi)
            # LIBERO's 50 within ours (1 mm: a body on a fixture's site sums four uniform draws,
            # whose corners 1,024 scenes rarely reach) ...
            assert (p.min(0) <= lo + 1e-3).all() and (p.max(0) >= hi - 1e-3).all(), (key, name)
            # ... and ours no wider than LIBERO's by more than 3 mm or 15% of our range a
            # side (its 50 draws leave about 1/51 of a range's width unseen at each end,
            # and more than 15% with odds 0.85^50 = 3e-4, over the ~400 sides checked
            # here), 8 mm for a body on a fixture's site (the corners of a sum of draws,
            # which 50 rarely reach).
            (kind,) = [s.kind for s in plan.steps if plan.entities[s.entity] == name]
            base = 8e-3 if kind in ("on_site", "in_site") else 3e-3
            tol = np.maximum(base, 0.15 * np.ptp(p, 0))
            assert (p.min(0) >= lo - tol).all() and (p.max(0) <= hi + tol).all(), (key, name)
    plan, out = drawn[("libero_object", 7)]
    for name, q in LIBERO_QUATS.items():
        np.testing.assert_allclose(
            out.quat[:, plan.entities.index(name)], np.tile(q, (SCENES, 1)), atol=1e-4
        )


def test_samples_lie_in_their_regions_by_libero_s_rule(drawn):
    """A fixture anywhere in its rectangle; a movable object within ``|w / 2 - r|`` of the
    rectangle's centre on each axis (the rectangle shrunk by its radius, or, narrower than
    the object, the crossed bounds' interval)."""
    for key in LIBERO_BOXES:
        plan, out = drawn[key]
        for step in plan.steps:
            if step.kind not in ("fixture", "table"):
                continue
            (x0, y0, x1, y1) = step.ranges[0]
            p = out.pos[:, step.entity, :2]
            c = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
            w = np.array([x1 - x0, y1 - y0])
            half = w / 2 if step.kind == "fixture" else np.abs(w / 2 - plan.radius[step.entity])
            assert (np.abs(p - c) <= half + 1e-6).all(), (key, plan.entities[step.entity])
            # and it fills that interval (a point where the region is as wide as the object)
            assert (np.ptp(p, axis=0) >= 0.8 * 2 * half - 1e-6).all()


def test_no_two_placed_objects_overlap_by_libero_s_test(drawn):
    for key in LIBERO_BOXES:
        plan, out = drawn[key]
        order = [s.entity for s in plan.steps]
        for n, step in enumerate(plan.steps):
            if not step.check:
                continue
            i, before = step.entity, np.asarray(order[:n], int)
            # LIBERO's test, written out here: within r + r' horizontally and
            # z - z' <= top' - bottom, against every body placed before it, every scene.
            xy = np.linalg.norm(out.pos[:, before, :2] - out.pos[:, i, None, :2], axis=-1)
            dz = out.pos[:, i, None, 2] - out.pos[:, before, 2]
            hit = (xy <= plan.radius[i] + plan.radius[before]) & (
                dz <= plan.top[before] - plan.bottom[i]
            )
            assert not hit.any(), (key, plan.entities[i])


def test_fixture_yaw_within_its_range_and_drawer_joint_from_open():
    spatial = bddl.load("libero_spatial", bddl.SUITE_TASKS["libero_spatial"][4])
    plan, out = _draw(spatial)
    cab = plan.entities.index("wooden_cabinet_1")
    lo, hi = spatial.region("main_table_cabinet_region").yaw_rotation
    yaw = out.yaw[:, cab]
    assert (yaw >= lo).all() and (yaw <= hi).all() and np.ptp(yaw) > 0.8 * (hi - lo)
    w, z = out.quat[:, cab, 0], out.quat[:, cab, 3]
    np.testing.assert_allclose(2 * np.arctan2(z, w), yaw, atol=1e-5)
    # (Open wooden_cabinet_1_top_region): the top drawer in [-0.16, -0.14]; the others 0.
    top = out.joints[:, plan.joints.index("wooden_cabinet_1/top_level")]
    assert (top >= -0.16).all() and (top <= -0.14).all() and np.ptp(top) > 0.015
    assert (out.joints[:, plan.joints.index("wooden_cabinet_1/middle_level")] == 0).all()
    # The bowl in the drawer rides with it: it sits at the top region's site.
    bowl = plan.entities.index("akita_black_bowl_1")
    site = lp.SITES[("wooden_cabinet", "top_region")]
    for s in range(0, SCENES, 37):
        c, _ = lp.site_frame(out.pos[s, cab], out.quat[s, cab], site, top[s])
        np.testing.assert_allclose(out.pos[s, bowl, :2], np.asarray(c)[:2], atol=1e-5)
    goal = bddl.load("libero_goal", bddl.SUITE_TASKS["libero_goal"][0])
    plan, out = _draw(goal)
    for name in ("wooden_cabinet_1", "wine_rack_1"):  # yaw (pi, pi)
        np.testing.assert_allclose(out.yaw[:, plan.entities.index(name)], np.pi, atol=1e-6)
    assert (out.yaw[:, plan.entities.index("flat_stove_1")] == 0).all()  # LIBERO's default
    assert (out.joints == 0).all()


CROWD = """(define (problem P) (:domain robosuite) (:language Crowd)
  (:regions (r (:target main_table) (:ranges ((0 0 SIDE SIDE)))))
  (:fixtures main_table - table)
  (:objects a_1 a_2 a_3 - akita_black_bowl)
  (:init (On a_1 main_table_r) (On a_2 main_table_r) (On a_3 main_table_r))
  (:goal (And (On a_1 a_2))))"""


def test_rejection_keeps_objects_apart_or_says_it_could_not():
    """Three bowls (radius 0.025) in one square: 0.2 m wide, always apart; 0.06 m wide
    (centres within 0.005 m of the middle), no room, and ``ok`` says so."""
    plan, out = _draw(bddl.parse(CROWD.replace("SIDE", "0.2")))
    assert out.ok.all()
    for i, j in ((0, 1), (0, 2), (1, 2)):
        assert (np.linalg.norm(out.pos[:, i, :2] - out.pos[:, j, :2], axis=-1) > 0.05).all()
    plan, out = _draw(bddl.parse(CROWD.replace("SIDE", "0.06")))
    assert not out.ok.any()


def test_sampler_is_the_jitted_sample_and_keys_matter():
    problem = bddl.load("libero_goal", bddl.SUITE_TASKS["libero_goal"][5])
    f = pl.sampler(problem, tries=TRIES)
    key = jax.random.PRNGKey(3)
    a, b = f(key), pl.sample(pl.make_plan(problem), key, TRIES)
    np.testing.assert_allclose(np.asarray(a.pos), np.asarray(b.pos), atol=1e-6)
    assert not np.allclose(np.asarray(f(jax.random.PRNGKey(4)).pos), np.asarray(a.pos))
