"""The Colosseum's factors as its configs define them: object colour per part, receiver
colour, distractor counts and spacing clear of the task's objects, background on the
walls (lab/suites.py COLOSSEUM_PARTS, COLOSSEUM_DISTRACTORS; mjxrobust/perturb.py)."""

import jax
import mujoco
import numpy as np
import pytest

from envs import registry
from envs.tabletop import hockey, scene
from lab import suites
from mjxrobust import perturb, render

# A floor, two obstacles and four spare geoms parked below it: the distractors' sampler
# on a model small enough to check by hand.
_XML = """
<mujoco><worldbody>
  <geom name="table" type="box" size="0.5 0.5 0.01" pos="0 0 -0.01"/>
  <body name="a" pos="0 0 0.02"><freejoint/><geom name="obst_a" type="sphere" size="0.05"/></body>
  <body name="b" pos="0.2 0 0.02"><freejoint/><geom name="obst_b" type="sphere" size="0.05"/></body>
  <geom name="s0" type="sphere" size="0.02" pos="0 0 -0.3" contype="0" conaffinity="0"/>
  <geom name="s1" type="sphere" size="0.02" pos="0.1 0 -0.3" contype="0" conaffinity="0"/>
  <geom name="s2" type="box" size="0.02 0.02 0.02" pos="0.2 0 -0.3" contype="0" conaffinity="0"/>
  <geom name="s3" type="sphere" size="0.03" pos="0.3 0 -0.3" contype="0" conaffinity="0"/>
</worldbody></mujoco>
"""


@pytest.fixture(scope="module")
def small():
    mj = mujoco.MjModel.from_xml_string(_XML)
    data = mujoco.MjData(mj)
    mujoco.mj_forward(mj, data)
    spares = tuple(mj.geom(n).id for n in ("s0", "s1", "s2", "s3"))
    avoid = (mj.geom("obst_a").id, mj.geom("obst_b").id)
    parked, rest = perturb.distractor_placement(mj, spares)
    base = render.default_variation(mj, 1)
    return mj, data, spares, avoid, parked, rest, base


def _distractors(small, region=((-0.3, -0.3), (0.3, 0.3)), count=2, **kw):
    mj, _, spares, avoid, parked, rest, _ = small
    return perturb.Distractors(
        spares,
        parked=parked,
        rest_height=rest,
        region=region,
        count=count,
        min_distance=0.05,
        radius=tuple(float(mj.geom_rbound[g]) for g in spares),
        avoid=avoid,
        avoid_radius=tuple(float(mj.geom_rbound[g]) for g in avoid),
        **kw,
    )


def _placed(factor, offsets, parked):
    """Per episode, the world (x, y) [E, count] of the distractors that moved, their geom
    index among the spares, and a check that exactly ``count`` moved."""
    moved = np.linalg.norm(offsets, axis=-1) > 0.1  # [E, N]: parked ones have 0 offset
    np.testing.assert_array_equal(moved.sum(-1), factor.count)
    np.testing.assert_array_equal(offsets[~moved], 0.0)
    idx = np.argsort(~moved, axis=-1, kind="stable")[:, : factor.count]  # [E, count]
    xy = np.take_along_axis(offsets[..., :2], idx[..., None], 1) + np.asarray(parked)[idx, :2]
    return xy, idx


def test_distractors_place_count_apart_and_clear_of_the_objects(small):
    mj, data, spares, avoid, parked, _, base = small
    factor = _distractors(small)
    xpos = np.asarray(data.geom_xpos)
    keys = jax.random.split(jax.random.key(0), 300)
    offsets = np.asarray(jax.vmap(lambda k: factor.sample_in(k, base, xpos).geom_pos_offset)(keys))[
        :, list(spares)
    ]
    # count = 2 of the 4 move every episode (this region has room), the others stay
    # parked; which two is drawn per episode, so every spare shows up.
    placed, idx = _placed(factor, offsets, parked)
    assert set(np.unique(idx)) == {0, 1, 2, 3}
    r = mj.geom_rbound[list(spares)][idx]  # [E, 2]
    gap = np.linalg.norm(placed[:, 0] - placed[:, 1], axis=-1)
    assert np.all(gap >= np.maximum(0.05, r.sum(-1)) - 1e-6), gap.min()
    for a in avoid:
        d = np.linalg.norm(placed - xpos[a, :2], axis=-1)  # [episodes, 2]
        assert np.all(d >= r + mj.geom_rbound[a] - 1e-6), (mj.geom(a).name, d.min())
    # The draws spread over the region: both halves of x are used.
    assert (placed[..., 0] < 0).mean() > 0.2 and (placed[..., 0] > 0).mean() > 0.2


def test_distractors_keep_only_each_others_spacing_without_the_scene(small):
    # sample() has no reset state: it keeps the distractors apart and may overlap the
    # obstacles; given the state (sample_in) it never does, with the same keys.
    _, data, spares, avoid, parked, _, base = small
    factor = _distractors(small, count=4)
    keys = jax.random.split(jax.random.key(1), 200)
    without = np.asarray(jax.vmap(lambda k: factor.sample(k, base).geom_pos_offset)(keys))
    placed = without[:, list(spares), :2] + np.asarray(parked)[None, :, :2]
    near_a = np.linalg.norm(placed - np.asarray(data.geom_xpos)[avoid[0], :2], axis=-1) < 0.06
    assert near_a.any()  # without the state a distractor lands on the obstacle sometimes


def test_distractors_that_cannot_fit_stay_parked(small):
    # A 4 cm square holds one 2 cm sphere's centre but never a second 5 cm away from it.
    mj, data, spares, _, _, _, base = small
    region = ((0.38, 0.38), (0.42, 0.42))  # far from both obstacles
    factor = _distractors(small, region=region, count=2, tries=16)
    out = factor.sample_in(jax.random.key(2), base, np.asarray(data.geom_xpos))
    off = np.asarray(out.geom_pos_offset)[list(spares)]
    moved = np.linalg.norm(off, axis=-1) > 0.1
    assert moved.sum() == 1  # one placed; no room left for the second: parked


def test_distractors_refuse_bad_arguments(small):
    with pytest.raises(ValueError, match="count"):
        _distractors(small, count=5)
    mj, _, spares, avoid, parked, rest, _ = small
    with pytest.raises(ValueError, match="avoid_radius"):
        perturb.Distractors(spares, parked=parked, rest_height=rest, region=((0, 0), (1, 1)),
                            avoid=avoid, avoid_radius=(0.1,))  # fmt: skip


def test_palette_colour_draws_one_colour_per_part():
    mj = mujoco.MjModel.from_xml_string(_XML)
    base = render.default_variation(mj, 1)
    ids = (1, 2, 3)
    factor = perturb.PaletteColour(ids, parts=(0, 0, 1))
    rgb = np.asarray(
        jax.vmap(lambda k: factor.sample(k, base).geom_rgb)(
            jax.random.split(jax.random.key(0), 400)
        )
    )[:, list(ids)]
    np.testing.assert_array_equal(rgb[:, 0], rgb[:, 1])  # one part, one colour
    same = np.all(rgb[:, 0] == rgb[:, 2], axis=-1).mean()
    assert 0.01 <= same <= 0.12, same  # independent draws from 20 colours: 1/20
    with pytest.raises(ValueError, match="parts"):
        perturb.PaletteColour(ids, parts=(0, 2, 2))


@pytest.fixture(scope="module")
def hockey_env():
    return registry.make("hockey")


def test_hockey_factors_follow_its_colosseum_config(hockey_env):
    conds = {c.name: c for c in suites.make_suite("colosseum-factors", hockey_env).conditions}
    # DisDP's Fig. 3 grid keeps its seven factors
    seven = [c.name for c in suites.colosseum_variations(hockey_env, "hockey")]
    assert len(seven) == 8 and "receiver-colour" not in seven
    mj = hockey_env.mj_model
    names = lambda ids: {mj.geom(g).name for g in ids}  # noqa: E731
    # manip_obj_color: [hockey_stick]; recv_obj_color: [hockey_ball]; the goal neither.
    (obj,) = conds["object-colour"].factors
    assert names(obj.geom_ids) == {hockey.STICK, hockey.BLADE} and set(obj.parts) == {0}
    (recv,) = conds["receiver-colour"].factors
    assert names(recv.geom_ids) == {hockey.BALL}
    (dis,) = conds["distractors"].factors
    assert dis.count == 2 and dis.min_distance == 0.05
    assert {hockey.BALL, hockey.STICK, *hockey.GOAL_GEOMS} <= names(dis.avoid)
    assert not names(dis.avoid) & (set(scene.DISTRACTOR_GEOMS) | {"table"})
    # background_texture: the four walls, one texture; the floor stays.
    (bg,) = conds["background-texture"].factors
    assert names(bg.geom_ids) == set(scene.ROOM_GEOMS) - {"floor"} and bg.same


def test_receiver_colour_only_where_the_config_has_one():
    with_recv = {t for t, p in suites.COLOSSEUM_PARTS.items() if "receiver" in p}
    assert with_recv == {
        "basketball_in_hoop", "reach_and_drag", "meat_on_grill", "move_hanger", "hockey",
        "scoop_with_spatula",
    }  # fmt: skip
    counts = suites.COLOSSEUM_DISTRACTORS
    assert counts["basketball_in_hoop"] == counts["move_hanger"] == 4
    assert {counts[t] for t in counts if t not in ("basketball_in_hoop", "move_hanger")} == {2}
    # every task's parts name geoms of its scene, each geom in one part only
    for task, roles in suites.COLOSSEUM_PARTS.items():
        flat = [g for parts in roles.values() for part in parts for g in part]
        assert len(flat) == len(set(flat)), task
        assert set(flat) == set(suites.TASK_GEOMS[task]["object"]) | set(
            suites.TASK_GEOMS[task]["receiver"]
        ), task


def test_perturbation_wrapper_keeps_distractors_clear_of_the_reset_objects():
    # Through the evaluation's own path (PerturbationWrapper, the suite's sample_fn):
    # the distractors of 16 episodes clear the block and target where each episode
    # reset them.
    import jax.numpy as jnp

    from envs.tabletop.env import Tabletop, TabletopConfig
    from eval import robustness

    env = Tabletop(TabletopConfig(task="slide_block_to_target", height=8, width=8))
    suite = suites.make_suite("colosseum-variations", env).select(["distractors"])
    wrapped = robustness.PerturbationWrapper(
        env, robustness.make_suite_sample_fn(suite, len(env.camera_names), jnp.int32(0))
    )
    state = jax.jit(jax.vmap(wrapped.reset))(jax.random.split(jax.random.key(4), 16))
    (factor,) = suite.conditions[0].factors
    mj = env.mj_model
    spares = list(factor.geom_ids)
    xpos = np.asarray(state.pipeline_state.geom_xpos)  # [16, G, 3] at reset
    offset = np.asarray(state.info["variation"].geom_pos_offset)[:, spares]
    placed, idx = _placed(factor, offset, factor.parked)  # two placed per episode
    r = mj.geom_rbound[spares][idx]
    for name in ("block", "target"):
        g = mj.geom(name).id
        d = np.linalg.norm(placed - xpos[:, g : g + 1, :2], axis=-1)
        assert np.all(d >= r + mj.geom_rbound[g] - 1e-6), (name, d.min())
