"""Push-T: geometry, env contract, brax wrappers, success, expert (tiny shapes, CPU)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers import training as brax_training

from envs import registry
from envs.pusht import expert as expert_lib
from envs.pusht import geometry
from envs.pusht.env import GOAL_POSE, PushT, PushTConfig
from mjxrobust.rollout import episode_keys, legacy_key, make_rollout

RES = 16


@pytest.fixture(scope="module")
def env() -> PushT:
    return PushT(PushTConfig(height=RES, width=RES))


@pytest.fixture(scope="module")
def jit_fns(env):
    return jax.jit(env.reset), jax.jit(env.step)


@pytest.fixture(scope="module")
def plain():
    """The env without frames (absolute actions) and its jitted reset and step, compiled
    once for the tests that read poses, not pixels."""
    env = PushT(PushTConfig(render=False))
    return env, jax.jit(env.reset), jax.jit(env.step)


# -- geometry -------------------------------------------------------------------------


def test_t_area_and_centroid():
    # Bar 120 x 30 mm plus stem 30 x 90 mm: 3600 + 2700 = 6300 mm^2; centroid
    # y = (3600 * 15 + 2700 * 75) / 6300 = 40.714 mm.
    assert geometry.AREA == pytest.approx(6300e-6)
    assert geometry.CENTROID[1] == pytest.approx(0.040714, abs=1e-6)
    # Farthest point from the centroid: stem corner (15, 120) mm -> hypot(15, 79.29) mm.
    assert geometry.RADIUS == pytest.approx(np.hypot(0.015, 0.12 - 0.040714), abs=1e-6)


def test_centroid_follows_the_pose():
    # Centroid (0, 40.714 mm) in the T frame; rotated by 90 deg it lies at (-40.714, 0) mm
    # from the origin, then shifted by (0.1, 0.2).
    poses = jnp.array([[0.0, 0.0, 0.0], [0.1, 0.2, jnp.pi / 2]])
    np.testing.assert_allclose(
        geometry.centroid(poses), [[0.0, 0.040714], [0.1 - 0.040714, 0.2]], atol=1e-6
    )


def test_inside_and_signed_distance_hand_points():
    pts = jnp.array(
        [
            [0.0, 0.01],  # in the bar
            [0.0, 0.10],  # in the stem
            [0.05, 0.05],  # beside the stem, above the bar: outside
            [0.0, -0.02],  # 2 cm below the bar's outer edge
            [0.08, 0.015],  # 2 cm beyond the bar's end
        ]
    )
    np.testing.assert_array_equal(geometry.inside(pts), [True, True, False, False, False])
    sd = geometry.signed_distance(pts)
    # (0.05, 0.05): nearest is the stem side x = 0.015 (0.035 away) or the bar's inner
    # edge y = 0.03 (0.02 away) -> 0.02.
    np.testing.assert_allclose(sd[2:], [0.02, 0.02, 0.02], atol=1e-6)
    # (0, 0.01) is 1 cm inside the bar's outer edge (y = 0).
    assert float(sd[0]) == pytest.approx(-0.01, abs=1e-6)


def test_coverage_hand_cases():
    goal = jnp.asarray(GOAL_POSE)
    assert float(geometry.coverage(goal, goal)) == pytest.approx(1.0)
    far = goal.at[0].add(0.5)
    assert float(geometry.coverage(far, goal)) == 0.0
    # Axis-aligned T shifted by +15 mm in x: the bar keeps (120 - 15) x 30 = 3150 mm^2,
    # the stem (30 - 15) x 90 = 1350 mm^2 -> 4500 / 6300 = 0.714.
    base = jnp.array([0.0, 0.0, 0.0])
    shifted = base.at[0].set(0.015)
    assert float(geometry.coverage(shifted, base)) == pytest.approx(4500 / 6300, abs=0.01)
    # Rotated by pi about the bar's outer-edge midpoint, the T points the other way:
    # the two Ts only touch along y = 0 -> no overlap.
    flipped = base.at[2].set(jnp.pi)
    assert float(geometry.coverage(flipped, base)) == pytest.approx(0.0, abs=0.01)


# -- env contract -----------------------------------------------------------------------


def test_reset_and_step_shapes(env, jit_fns):
    reset, step = jit_fns
    s = reset(jax.random.key(0))
    assert s.obs["rgb"].shape == (2, RES, RES, 3) and s.obs["rgb"].dtype == jnp.uint8
    assert s.obs["proprio"].shape == (2,)
    assert env.observation_size == {"rgb": (2, RES, RES, 3), "proprio": (2,)}
    for key in ("block_pose", "target_pose", "tool_pos", "variation"):
        assert key in s.info
    s2 = step(s, s.info["tool_pos"] + 0.01)
    assert int(s2.info["step"]) == 1
    for leaf in jax.tree.leaves((s2.obs["proprio"], s2.reward, s2.metrics)):
        assert bool(jnp.all(jnp.isfinite(leaf)))
    # Position control: the tip moves towards the commanded point by gym-pusht's PD law,
    # v += (100 (target - x) - 20 v) dt, x += v dt, ten 10 ms steps from rest (a numpy
    # loop; near the continuous 1 - 2/e of the way, 2.6 mm of the 10 mm).
    x, v = 0.0, 0.0
    for _ in range(10):
        v += (100 * (0.01 - x) - 20 * v) * 0.01
        x += v * 0.01
    moved = np.asarray(s2.info["tool_pos"] - s.info["tool_pos"])
    np.testing.assert_allclose(moved, [x, x], rtol=1e-4)


def test_image_mode_has_no_proprio():
    env = PushT(PushTConfig(obs_mode="image", height=RES, width=RES))
    assert set(env.observation_size) == {"rgb"}


def test_state_mode_observes_tool_and_block_without_frames():
    env = PushT(PushTConfig(obs_mode="state", render=False))
    assert env.observation_size == {"proprio": (6,)}
    s = jax.jit(env.reset)(jax.random.key(3))
    x, y, yaw = np.asarray(s.info["block_pose"])
    expected = [*np.asarray(s.info["tool_pos"]), x, y, np.cos(yaw), np.sin(yaw)]
    np.testing.assert_allclose(s.obs["proprio"], expected, atol=1e-6)
    assert "rgb" not in s.obs


def test_delta_actions_command_the_same_targets_as_absolute_ones(plain):
    absolute, reset, step = plain
    delta = PushT(PushTConfig(render=False, action_mode="delta"))
    s = reset(jax.random.key(4))
    target = s.info["tool_pos"] + jnp.array([0.02, -0.01])
    a = delta.action_from_target(s.pipeline_state.qpos, target)
    np.testing.assert_allclose(a, [0.02, -0.01], atol=1e-6)
    np.testing.assert_allclose(delta.target_from_action(s.pipeline_state.qpos, a), target)
    np.testing.assert_allclose(absolute.action_from_target(s.pipeline_state.qpos, target), target)
    s_abs = step(s, target)
    s_del = jax.jit(delta.step)(s, a)
    np.testing.assert_allclose(s_abs.pipeline_state.qpos, s_del.pipeline_state.qpos, atol=1e-6)


def test_expert_speaks_the_env_action_mode(plain):
    absolute, reset, _ = plain
    delta = PushT(PushTConfig(render=False, action_mode="delta"))
    s = reset(jax.random.key(5))
    key = jax.random.key(0)
    target = registry.make_expert("pusht", absolute)(s, key)
    offset = registry.make_expert("pusht", delta)(s, key)
    np.testing.assert_allclose(offset, target - s.info["tool_pos"], atol=1e-6)


def test_bad_config_is_rejected():
    with pytest.raises(ValueError, match="obs_mode"):
        PushT(PushTConfig(obs_mode="depth"))
    with pytest.raises(ValueError, match="action_mode"):
        PushT(PushTConfig(action_mode="velocity"))
    with pytest.raises(ValueError, match="render=True"):
        PushT(PushTConfig(obs_mode="image", render=False))
    with pytest.raises(ValueError, match="valid fields"):
        registry.make("pusht", heigth=32)
    with pytest.raises(ValueError, match="known envs"):
        registry.make("push-t")


def test_initial_poses_in_range_and_not_solved(plain):
    env = plain[0]  # the layouts do not depend on rendering: no frames to compile
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(3), 64))
    block = np.asarray(states.info["block_pose"])
    tool = np.asarray(states.info["tool_pos"])
    assert np.all(np.abs(block[:, :2]) <= env.config.block_range + 1e-6)
    assert np.all(np.abs(tool) <= env.config.tool_range + 1e-6)
    assert np.all(np.asarray(states.metrics["success"]) == 0)
    # The tip never starts inside the block.
    sd = jax.vmap(lambda b, t: geometry.signed_distance(geometry.to_local(b, t[None]))[0])(
        block, tool
    )
    assert np.all(np.asarray(sd) > 0.015)
    # Yaw spreads over the whole circle.
    assert block[:, 2].min() < -2.0 and block[:, 2].max() > 2.0


def test_success_margin(env):
    goal = jnp.asarray(GOAL_POSE)
    inside = goal + jnp.array([0.019, 0.0, 0.0])
    rot_out = goal + jnp.array([0.0, 0.0, np.deg2rad(10.5)])
    pos_out = goal + jnp.array([0.0, 0.021, 0.0])
    err = env.normalised_error(jnp.stack([inside, rot_out, pos_out]), goal)
    assert float(err[0]) < 1 and float(err[1]) > 1 and float(err[2]) > 1


def test_rendered_frames_follow_the_block(env, jit_fns):
    reset, _ = jit_fns
    s = reset(jax.random.key(0))
    block_geom = env.mj_model.geom("block_stem").id
    q = env.qpos_from(jnp.array([0.1, 0.1, 0.0]), jnp.array([-0.2, -0.2]))
    q2 = env.qpos_from(jnp.array([-0.1, 0.1, 0.0]), jnp.array([-0.2, -0.2]))
    f1 = env.render_qpos(q, s.info["variation"])
    f2 = env.render_qpos(q2, s.info["variation"])
    cols1 = np.nonzero((np.asarray(f1.seg[0]) == block_geom).any(0))[0]
    cols2 = np.nonzero((np.asarray(f2.seg[0]) == block_geom).any(0))[0]
    # Block moved from x = +0.1 to x = -0.1: its pixels move left in the scene camera.
    assert cols1.size and cols2.size and cols2.mean() < cols1.mean()


def test_brax_wrappers_run(env):
    wrapped = brax_training.wrap(env, episode_length=3, action_repeat=1)
    keys = jax.vmap(legacy_key)(jax.random.split(jax.random.key(0), 2))
    s = jax.jit(wrapped.reset)(keys)
    act = jnp.zeros((2, 2))
    step = jax.jit(wrapped.step)
    for _ in range(3):
        s = step(s, act)
    assert s.obs["rgb"].shape == (2, 2, RES, RES, 3)
    # EpisodeWrapper truncates after 3 steps and AutoReset starts over.
    assert np.all(np.asarray(s.info["truncation"]) == 1)


# -- expert -----------------------------------------------------------------------------


def test_expert_push_points_lie_on_the_outline():
    sd = geometry.signed_distance(jnp.asarray(expert_lib.CONTACTS))
    np.testing.assert_allclose(sd, 0.0, atol=1e-6)
    # Every push direction points into the block: a step along it enters the T.
    ahead = jnp.asarray(expert_lib.CONTACTS) + 0.002 * jnp.asarray(expert_lib.PUSH_DIRS)
    assert bool(jnp.all(geometry.inside(ahead)))


def test_expert_first_push_moves_block_toward_goal():
    # Block 8 cm right of the goal with the goal's yaw: the best push drives it -x.
    goal = jnp.asarray(GOAL_POSE)
    block = goal + jnp.array([0.08, 0.0, 0.0])
    c, u, twist = expert_lib.push_twists(block)
    xi = expert_lib.desired_twist(block, goal)
    best = int(jnp.argmax(twist @ xi))
    assert float(u[best, 0]) < -0.5


def test_expert_solves_episodes(plain):
    """12 random episodes, 300 steps: the expert solves at least 11 (measured 100 %)."""
    env = plain[0]
    expert = registry.make_expert("pusht", env)
    rollout = jax.jit(make_rollout(env, expert, 300, lambda s, a: s.metrics["success"]))
    _, final, success = rollout(episode_keys(7, "eval", 0, 12))
    assert int(np.sum(np.asarray(final.metrics["success"]))) >= 11
    # Purposeful: success is reached well before the horizon on average.
    first = np.argmax(np.asarray(success) > 0, axis=0)
    assert np.median(first) < 200
