"""Tabletop env with slide block to target: observations, cameras, success, expert, config errors.

Compiled functions are shared through one module fixture: a rendering env
(16x16, five cameras) for reset and one step, and a physics-only env whose
expert rollout (8 episodes) is one jitted scan.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tabletop_sim import check_whole_layout

from envs import registry
from envs.tabletop import expert as tabletop_expert
from envs.tabletop import scene, tasks
from envs.tabletop.env import Tabletop, TabletopConfig, stl_inputs

NUM_EPISODES = 8
STEPS = 120


@pytest.fixture(scope="module")
def sim():
    env = Tabletop(TabletopConfig(height=16, width=16, overhead=True))
    render_reset = jax.jit(env.reset)(jax.random.PRNGKey(0))

    phys = Tabletop(TabletopConfig(render=False, episode_steps=STEPS))
    # A host loop over one jitted batched step: the XLA CPU compile of a scan over
    # vmapped MJX steps takes many minutes, the single step tens of seconds.
    expert = jax.jit(jax.vmap(tabletop_expert.make_expert(phys)))
    step_b = jax.jit(jax.vmap(phys.step))
    keys = jax.random.split(jax.random.PRNGKey(7), NUM_EPISODES)
    final = jax.jit(jax.vmap(phys.reset))(keys)
    start_target = final.info["target_pose"][:, :2]
    s0 = jax.tree.map(lambda x: x[0], final)
    push_x = jnp.zeros((NUM_EPISODES, 7)).at[:, 0].set(1.0)
    s1 = jax.tree.map(lambda x: x[0], step_b(final, push_x))
    success = []
    for _ in range(STEPS):
        final = step_b(final, expert(final, keys))
        success.append(final.metrics["success"])
    success = jnp.stack(success, axis=1)  # [E, T]
    return SimpleNamespace(
        env=env,
        render_reset=render_reset,
        s0=s0,
        s1=s1,
        phys=phys,
        success=success,
        final=final,
        start_target=start_target,
    )


def test_obs_shapes_dtypes_and_camera_order(sim):
    env, s0, s1 = sim.env, sim.s0, sim.s1
    # DisDP's order: 0 left, 1 right, 2 wrist, 3 front; overhead appended when on.
    assert env.camera_names == ("left_shoulder", "right_shoulder", "wrist", "front", "overhead")
    assert scene.CAMERA_ORDER == env.camera_names[:4] == sim.phys.camera_names
    r = sim.render_reset
    assert r.obs["rgb"].shape == (5, 16, 16, 3) and r.obs["rgb"].dtype == jnp.uint8
    assert {k: v.shape for k, v in r.obs.items()} == env.observation_size
    for s in (r, s0, s1):
        assert s.obs["proprio"].shape == (8,) and s.obs["joints"].shape == (9,)
        assert all(bool(jnp.all(jnp.isfinite(v))) for k, v in s.obs.items() if k != "rgb")
    assert {k: v.shape for k, v in s0.obs.items()} == sim.phys.observation_size
    assert env.action_size == 7 and env.instruction == "slide the block to target"
    q = s0.obs["proprio"][3:7]
    np.testing.assert_allclose(float(jnp.linalg.norm(q)), 1.0, atol=1e-5)
    assert float(q[0]) >= 0.0
    assert float(s0.obs["proprio"][7]) < 1e-3  # gripper starts closed
    # +x action moved the TCP forward by about 1 cm (pos_scale), others about still.
    dp = np.asarray(s1.obs["proprio"][:3] - s0.obs["proprio"][:3])
    assert 0.005 < dp[0] < 0.015 and np.all(np.abs(dp[1:]) < 0.003)


def test_render_qpos_reproduces_the_observed_frames(sim):
    """Stored states re-render exactly: the whole scene (arm, block, target) is in qpos."""
    r = sim.render_reset
    frames = jax.jit(sim.env.render_qpos)(r.pipeline_state.qpos, r.info["variation"])
    np.testing.assert_array_equal(np.asarray(frames.rgb), np.asarray(r.obs["rgb"]))
    q = sim.env.task_q(r.pipeline_state.qpos)
    np.testing.assert_allclose(
        np.asarray(sim.env.task.target_pose(q)), np.asarray(r.info["target_pose"])
    )


def test_cameras_render_different_views(sim):
    rgb = np.asarray(sim.render_reset.obs["rgb"], np.float32)
    for i in range(rgb.shape[0]):
        assert rgb[i].std() > 1.0  # not a blank image
        for j in range(i):
            assert np.abs(rgb[i] - rgb[j]).mean() > 5.0, (i, j)


def test_success_false_at_reset_true_on_hand_set_state(sim):
    env, task = sim.env, sim.env.task
    assert float(sim.render_reset.metrics["success"]) == 0.0 and float(sim.s0.done) == 0.0
    target = jnp.asarray([0.1, -0.05, 0.0])
    on = tasks.Layout(jnp.asarray([0.11, -0.04, task.block_half, 0.3]), target)
    off = tasks.Layout(
        jnp.asarray([0.1 + task.target_half + 0.01, -0.05, task.block_half, 0.0]), target
    )
    var = env.default_variation(jax.random.PRNGKey(0))
    # Jitted: one compile (4 s on a 2-core CPU) for both states, where op-by-op
    # dispatch of the kinematics and the frames takes 16 s.
    state_at = jax.jit(env.state_at)
    s_on, s_off = state_at(on, var), state_at(off, var)
    assert float(s_on.metrics["success"]) == 1.0 and float(s_on.reward) == 1.0
    assert float(s_on.done) == 1.0
    assert float(s_off.metrics["success"]) == 0.0 and float(s_off.reward) == 0.0
    # The block's centre inside the patch but lifted off the table: no success.
    lifted = tasks.Layout(jnp.asarray([0.1, -0.05, 0.2, 0.0]), target)
    assert float(task.success(task.layout_qpos(lifted))) == 0.0
    # The task's coordinates round-trip the layout (robot joints first, task's after).
    q = env.task_q(s_on.pipeline_state.qpos)
    np.testing.assert_allclose(
        np.asarray(task.object_pose(q)), np.asarray(on.block_pose), atol=1e-6
    )
    np.testing.assert_allclose(np.asarray(task.target_pose(q)[:2]), np.asarray(target[:2]))
    np.testing.assert_allclose(float(task.target_pose(q)[2]), task.block_half, rtol=1e-6)


def test_stl_counts_a_block_resting_on_the_target_at_any_yaw():
    """The STL inputs ignore yaw (RLBench's success is positional) and the target
    pose is where the block centre rests, so a block parked on the target turned by
    0.7 rad meets the 2 cm / 10 deg criterion from the first step; 3 cm off does not."""
    from mjxrobust import metrics as metrics_lib

    steps, half = 60, tasks.SlideBlockToTarget().block_half
    target = jnp.asarray([0.1, -0.05, half, 0.0])
    on = jnp.broadcast_to(jnp.asarray([0.105, -0.05, half, 0.7]), (1, steps, 4))
    off = on.at[..., 0].add(0.03)
    for obj, expected in ((on, 1.0), (off, 0.0)):
        info = {"object_pose": obj, "target_pose": jnp.broadcast_to(target, (1, steps, 4))}
        pos, rot, tpos, trot, kind = stl_inputs(info)
        stl = metrics_lib.stl_metrics(pos, rot, tpos, trot, interval=20, rot_kind=kind)
        assert float(stl["success"][0]) == expected


def test_whole_layouts_turn_the_fixed_layout(sim):
    # RLBench's placement: block and target ``spacing`` apart along the base's x, the
    # pair placed and turned as one, the block's yaw the base's; no episode starts solved.
    task = sim.env.task
    assert task.placement == "whole"
    lay = jax.vmap(task.sample_layout)(jax.random.split(jax.random.PRNGKey(3), 512))
    b, t = np.asarray(lay.block_pose), np.asarray(lay.target_pos)
    world = np.stack(
        [b[:, [0, 1, 3]], np.stack([t[:, 0], t[:, 1], np.full(len(t), np.nan)], -1)], axis=1
    )
    half = task.spacing / 2
    pieces = np.asarray([[-half, 0.0, 0.0], [half, 0.0, 0.0]])
    check_whole_layout(world, pieces, task.base_region_x, task.base_region_y, task.base_yaw)
    np.testing.assert_allclose(b[:, 2], task.block_half)
    succ = jax.vmap(lambda lay: task.success(task.layout_qpos(lay)))(lay)
    assert float(succ.max()) == 0.0


def test_layouts_start_unsolved_and_in_range(sim):
    task = dataclasses.replace(sim.env.task, placement="independent")  # the earlier sampler
    lay = jax.vmap(task.sample_layout)(jax.random.split(jax.random.PRNGKey(3), 512))
    dist = np.linalg.norm(np.asarray(lay.block_pose[:, :2] - lay.target_pos[:, :2]), axis=-1)
    assert dist.min() >= task.min_distance - 1e-6 and dist.max() <= task.max_distance + 1e-6
    succ = jax.vmap(lambda lay: task.success(task.layout_qpos(lay)))(lay)
    assert float(succ.max()) == 0.0
    bx = np.asarray(lay.block_pose[:, 0])
    assert bx.min() >= task.region_x[0] and bx.max() <= task.region_x[1]


def test_expert_succeeds_in_most_episodes(sim):
    success = np.asarray(sim.success)  # [E, T]
    # A broken expert (wrong direction, never lowering, gripper in the way) scores ~0.
    assert success.max(axis=1).mean() >= 6 / NUM_EPISODES
    # done latches on success and the block rests on the table at the end.
    assert np.all(np.asarray(sim.final.done)[success.max(axis=1) > 0] == 1.0)
    # The target patch stays where the layout put it (its slide joints feel no force).
    target = sim.final.info["target_pose"][:, :2]
    np.testing.assert_allclose(np.asarray(target), np.asarray(sim.start_target), atol=1e-6)
    z = np.asarray(sim.final.info["object_pose"][:, 2])
    np.testing.assert_allclose(z, sim.phys.task.block_half, atol=0.005)


@pytest.mark.slow
def test_collect_writes_a_store_with_summary_and_views(tmp_path):
    """``train.collect`` on the tabletop task: a store, a summary without Push-T's
    coverage, and the views re-rendered from the stored qpos."""
    from lab.collect import CollectConfig, collect
    from mjxrobust.data import load_store

    out = tmp_path / "store"
    cfg = CollectConfig(
        env="slide_block_to_target", episodes=2, steps=25, out=out, views=1, resolution=16
    )
    result = collect(cfg, progress=False)
    assert result["episodes"] == 2 and "final_coverage" not in result
    assert 0.0 <= result["success_rate"] <= 1.0
    store = load_store(out, "slide_block_to_target")
    assert store.num_episodes == 2 and store.steps["qpos"].shape[:2] == (2, 25)
    assert (out / "views.png").stat().st_size > 0 and (out / "report.md").exists()


def test_registered():
    assert "slide_block_to_target" in registry.names()
    env = registry.make("slide_block_to_target", render=False)
    assert isinstance(env, Tabletop)
    assert callable(registry.make_expert("slide_block_to_target", env))


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"task": "stack_blocks"}, "unknown tabletop task"),
        ({"height": 0}, "image size"),
        ({"control_dt": 0.003}, "multiple"),
        ({"episode_steps": 0}, "episode_steps"),
    ],
)
def test_bad_config_errors(overrides, match):
    with pytest.raises(ValueError, match=match):
        Tabletop(TabletopConfig(**overrides))


def test_bad_task_settings_error():
    with pytest.raises(ValueError, match="min_distance"):
        tasks.SlideBlockToTarget(min_distance=0.05).validate()
    with pytest.raises(ValueError, match="region_x"):
        tasks.SlideBlockToTarget(region_x=(0.2, 0.1)).validate()
