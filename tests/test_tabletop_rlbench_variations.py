"""RLBench's task variations: open drawer's three drawers, meat on grill's two meats and
reach and drag's 20 target colours, each drawn per episode (or fixed by config), kept in
``qpos``, named in the episode's instruction, scored by its own success rule and
recorded in the demonstration store.

The strings and colours below are transcribed by hand from RLBench's
``rlbench/tasks/open_drawer.py``, ``meat_on_grill.py``, ``reach_and_drag.py`` and
``rlbench/const.py``. Success rules are checked on hand-made ``q`` (no physics);
resets share one jitted batched reset per task (module fixture); the expert
rollouts per variation and the demo store are behind ``slow``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import registry
from envs.tabletop import drag, drawer, meat, robot
from envs.tabletop.env import Tabletop, TabletopConfig

TASKS = ("open_drawer", "meat_on_grill", "reach_and_drag")
NUM_VARIATIONS = {"open_drawer": 3, "meat_on_grill": 2, "reach_and_drag": 20}
NUM_RESETS = 400


KEYS = jax.random.split(jax.random.PRNGKey(5), NUM_RESETS)


def _reset_qpos_info(env: Tabletop) -> tuple:
    """``(qpos, info)`` [NUM_RESETS, ...] (numpy) of ``env``'s resets from ``KEYS``."""
    pick = lambda s: (s.pipeline_state.qpos, s.info)  # noqa: E731
    return jax.tree.map(np.asarray, jax.jit(jax.vmap(lambda k: pick(env.reset(k))))(KEYS))


@pytest.fixture(scope="module")
def resets():
    """Per task: the env (variation drawn per episode), its resets' ``(qpos, info)`` from
    ``KEYS``, and the task ``q`` the same keys lay out with variation 1 fixed (the env's
    reset draws the layout from the first half of its key)."""
    out = {}
    for name in TASKS:
        env = Tabletop(TabletopConfig(task=name, render=False))
        fixed = Tabletop(TabletopConfig(task=name, render=False, variation=1)).task
        layout_q = jax.jit(
            jax.vmap(lambda k, t=fixed: t.layout_qpos(t.sample_layout(jax.random.split(k)[0])))
        )
        out[name] = (env, _reset_qpos_info(env), np.asarray(layout_q(KEYS)))
    return out


# -- RLBench's data ------------------------------------------------------------------------


def test_colour_table_is_rlbench_s():
    # rlbench/const.py ``colors``: 20 entries, red first, white last; a few read off it.
    assert len(drag.COLORS) == 20 == drag.ReachAndDrag.num_variations
    names = [n for n, _ in drag.COLORS]
    assert len(set(names)) == 20
    assert drag.COLORS[0] == ("red", (1.0, 0.0, 0.0))
    assert drag.COLORS[1] == ("maroon", (0.5, 0.0, 0.0))
    assert drag.COLORS[9] == ("silver", (0.75, 0.75, 0.75))
    assert drag.COLORS[11] == ("orange", (1.0, 0.5, 0.0))
    assert drag.COLORS[14] == ("teal", (0.0, 0.5, 0.5))
    assert drag.COLORS[17] == ("rose", (1.0, 0.0, 0.5))
    assert drag.COLORS[19] == ("white", (1.0, 1.0, 1.0))
    assert names[15:17] == ["azure", "violet"]


def test_instructions_are_rlbench_s_init_episode_strings():
    assert drawer.OpenDrawer.instructions(1) == (
        "open middle drawer",
        "grip the middle handle and pull the middle drawer open",
        "slide the middle drawer open",
    )
    assert meat.MeatOnGrill.instructions(0) == (
        "put the chicken on the grill",
        "pick up the chicken and place it on the grill",
        "grill the chicken",
    )
    assert drag.ReachAndDrag.instructions(4) == (
        "use the stick to drag the cube onto the blue target",
        "pick up the stick and use it to push or pull the cube onto the blue target",
        "drag the block towards the blue square on the table top",
        "grasping the stick by one end, pick it up and use the its other end to move the "
        "block onto the blue target",
    )
    assert drawer.DRAWERS == ("bottom", "middle", "top")
    assert meat.MEATS == ("chicken", "steak")  # RLBench's index 0 is the chicken


# -- per-episode variation and instruction -------------------------------------------------


@pytest.mark.parametrize("name", TASKS)
def test_variation_and_instruction_per_episode(resets, name):
    env, (qpos, info), _ = resets[name]
    n = NUM_VARIATIONS[name]
    assert env.num_variations == n
    k = info["task_variation"]
    # The index in info is the one kept in qpos (the task's last coordinate).
    np.testing.assert_array_equal(k, np.round(qpos[:, -1]).astype(int))
    # Every variation comes up, about uniformly (400 draws: 400 / n each).
    counts = np.bincount(k, minlength=n)
    assert counts.min() > 0.5 * NUM_RESETS / n, counts
    # The instruction is one of the episode's variation's paraphrases, and each of them
    # comes up.
    texts = [env.instruction_text(i) for i in info["instruction"]]
    for kk, text in zip(k, texts, strict=True):
        assert text in env.task.instructions(int(kk))
    for kk in range(min(n, 3)):
        said = {t for t, v in zip(texts, k, strict=True) if v == kk}
        assert said == set(env.task.instructions(kk)), (kk, said)
    # The variation's name is in its instructions.
    names = env.task.variation_names
    assert all(names[int(v)] in t for v, t in zip(k, texts, strict=True))


@pytest.mark.parametrize("name", TASKS)
def test_fixed_variation_keeps_the_layout(resets, name):
    """``TabletopConfig.variation`` fixes the variation; the layout of a key is the same
    as when the variation is drawn (the variation has its own random stream)."""
    env, (qpos, _), q_fixed = resets[name]
    np.testing.assert_array_equal(q_fixed[:, -1], 1.0)
    # Equal up to float rounding (the two programs fuse the yaw quaternions differently).
    np.testing.assert_allclose(q_fixed[:, :-1], qpos[:, robot.NQ : -1], atol=1e-6)


def test_fixed_variation_episodes_and_instructions(resets):
    """The env with ``variation`` fixed: every episode is that variation, the instructions
    are its paraphrases (each of them drawn)."""
    env = Tabletop(TabletopConfig(task="open_drawer", render=False, variation=2))
    qpos, info = _reset_qpos_info(env)
    assert (info["task_variation"] == 2).all()
    np.testing.assert_array_equal(qpos[:, -1], 2.0)
    texts = {env.instruction_text(i) for i in info["instruction"]}
    assert texts == set(drawer.OpenDrawer.instructions(2))
    assert env.instruction == "open top drawer"


def test_bad_variation_settings_error():
    with pytest.raises(ValueError, match="variation"):
        TabletopConfig(task="open_drawer", variation=3).validate()
    with pytest.raises(ValueError, match="variation"):
        TabletopConfig(task="reach_and_drag", variation=-2).validate()
    with pytest.raises(ValueError, match="no variations"):
        TabletopConfig(task="close_box", variation=0).validate()
    TabletopConfig(task="reach_and_drag", variation=19).validate()


# -- success per variation -----------------------------------------------------------------


@pytest.mark.parametrize("k", range(3))
def test_drawer_success_is_the_variation_s_drawer_travel(k):
    task = drawer.OpenDrawer()
    chest = [0.19, -0.03, 0.2]

    def q(openings):
        return jnp.asarray(chest + list(openings) + [float(k)], jnp.float32)

    for travel, expected in ((0.1501, 1.0), (0.15, 0.0), (0.149, 0.0), (0.17, 1.0)):
        openings = [0.0, 0.0, 0.0]
        openings[k] = travel
        assert float(task.success(q(openings))) == expected, (k, travel)
    # The other two drawers fully open do not count.
    others = [0.18, 0.18, 0.18]
    others[k] = 0.0
    assert float(task.success(q(others))) == 0.0


@pytest.mark.parametrize("k", range(2))
def test_meat_success_is_the_variation_s_meat_on_the_grate(k):
    task = meat.MeatOnGrill()
    h = task.meat_half[2]
    lying = task.grate_height + h
    grill = [0.18, 0.05, 0.0]
    table = [[-0.05, -0.1, h], [-0.05, 0.06, h]]

    def q(xyz, which):
        meats = [list(p) + [1.0, 0.0, 0.0, 0.0] for p in table]
        meats[which] = list(xyz) + [1.0, 0.0, 0.0, 0.0]
        return jnp.asarray(meats[0] + meats[1] + grill + [float(k)], jnp.float32)

    # Over the grate at the lying height (inside rest_tol 6 mm) vs above the band or
    # past the grate's 6 cm half depth.
    for xyz, expected in (
        ((0.18, 0.05, lying), 1.0),
        ((0.18, 0.05, lying + 0.0055), 1.0),
        ((0.18, 0.05, lying + 0.0065), 0.0),
        ((0.18 + 0.059, 0.05, lying), 1.0),
        ((0.18 + 0.061, 0.05, lying), 0.0),
    ):
        assert float(task.success(q(xyz, k))) == expected, (k, xyz)
        # The other meat there instead: never a success of this variation.
        assert float(task.success(q(xyz, 1 - k))) == 0.0, (k, xyz)


def test_drag_success_is_the_same_for_every_colour():
    task = drag.ReachAndDrag()
    h, half = task.cube_half, task.target_half
    stick = [-0.13, 0.0, 0.01, 1.0, 0.0, 0.0, 0.0]
    for k in range(20):
        for dx, expected in ((half - 0.001, 1.0), (half + 0.001, 0.0)):
            cube = [0.02 + dx, -0.03, h, 1.0, 0.0, 0.0, 0.0]
            q = jnp.asarray(cube + stick + [0.02, -0.03, float(k)], jnp.float32)
            assert float(task.success(q)) == expected, (k, dx)


# -- the target's colour ---------------------------------------------------------------------


def test_drag_target_takes_the_variation_s_colour(resets):
    env, (qpos, info), _ = resets["reach_and_drag"]
    m = env.mj_model
    target = m.geom(drag.TARGET).id
    rgb = np.asarray([c for _, c in drag.COLORS], np.float32)
    got = info["variation"].geom_rgb[:, target]
    np.testing.assert_allclose(got, rgb[info["task_variation"]], atol=1e-7)
    # No other geom's colour depends on the variation.
    base = np.asarray(env.default_variation(None).geom_rgb)
    others = np.delete(info["variation"].geom_rgb, target, axis=1)
    np.testing.assert_array_equal(others, np.broadcast_to(np.delete(base, target, 0), others.shape))


def test_drag_frames_show_the_colour_from_qpos():
    """``render_qpos`` (how stored states are re-rendered) draws the target in the colour
    of the variation in ``qpos``: the target's pixels are red under variation 0 and blue
    under variation 4, every other pixel unchanged."""
    env = Tabletop(TabletopConfig(task="reach_and_drag", height=16, width=16, cameras=("front",)))
    base = env.default_variation(None)
    # The earlier sampler's layout of this key shows the target to the 16 px front view
    # (in RLBench's turned layouts the cube or the stick may hide it).
    task = dataclasses.replace(env.task, placement="independent")
    layout = task.sample_layout(jax.random.PRNGKey(2))
    q = np.concatenate([env.rest_qpos, np.asarray(task.layout_qpos(layout))])
    render = jax.jit(lambda qpos: env.render_qpos(qpos, base))
    red = render(jnp.asarray(q).at[-1].set(0.0))
    blue = render(jnp.asarray(q).at[-1].set(4.0))
    seg = np.asarray(red.seg)[0]
    on = seg == env.mj_model.geom(drag.TARGET).id
    assert on.sum() >= 2
    r, b = np.asarray(red.rgb[0], float), np.asarray(blue.rgb[0], float)
    assert (r[on][:, 0] > r[on][:, 2] + 30).all() and (b[on][:, 2] > b[on][:, 0] + 30).all()
    np.testing.assert_array_equal(r[~on], b[~on])


# -- the experts per variation and the demo store (slow) --------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize(
    "name,k",
    [("open_drawer", 0), ("open_drawer", 1), ("open_drawer", 2), ("meat_on_grill", 0),
     ("meat_on_grill", 1), ("reach_and_drag", 11)],
)  # fmt: skip
def test_expert_succeeds_in_every_variation(name, k):
    from tabletop_sim import expert_rollout

    def make_expert(env):
        return registry.make_expert(name, env)

    sim = expert_rollout(name, make_expert, num_episodes=6, steps=150, seed=21, variation=k)
    assert (sim.qpos[:, 0, -1] == k).all()
    # docs/tabletop.md: >= 0.95 per variation over 50-100 episodes; at least 5 of 6 here.
    assert sim.success[:, -1].sum() >= 5, sim.success[:, -1]


@pytest.mark.slow
def test_demo_store_records_variation_and_instruction(tmp_path):
    from lab import collect
    from mjxrobust.data import load_store

    cfg = collect.CollectConfig(
        env="open_drawer", episodes=3, out=tmp_path / "d", batch_size=3, steps=21, views=0,
        variation=2,
    )  # fmt: skip
    collect.collect(cfg, progress=False)
    store = load_store(tmp_path / "d", "open_drawer")
    np.testing.assert_array_equal(store.episodes["task_variation"], [2, 2, 2])
    env = registry.make("open_drawer", render=False)
    texts = {env.instruction_text(i) for i in store.episodes["instruction"]}
    assert texts <= set(drawer.OpenDrawer.instructions(2))
    np.testing.assert_array_equal(np.asarray(store.steps["qpos"])[:, :, robot.NQ + 6], 2.0)
    with pytest.raises(ValueError, match="--variation"):
        collect.env_overrides("pusht", "", 1)
    assert dataclasses.asdict(cfg)["variation"] == 2
