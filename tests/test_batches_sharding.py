"""On-device training batches with re-rendered frames; data-parallel sharding."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxrobust.data import normalize as norm_lib
from mjxrobust.data import sequence as seq_lib
from mjxrobust.data.batches import make_sample_batch_fn, render_stored_frames


def _arrays(num_eps=3, t=10):
    e = np.arange(num_eps)[:, None, None].astype(np.float32)
    steps = np.arange(t)[None, :, None].astype(np.float32)
    qpos = np.concatenate([e + 0 * steps, steps + 0 * e], -1)  # qpos[e, t] = (e, t)
    return {
        "qpos": jnp.asarray(qpos),
        "obs": {"proprio": jnp.asarray(10 * steps + e)},
        "action": jnp.asarray(np.concatenate([steps + 0 * e, -steps + 0 * e], -1)),
    }


def _render(qpos):
    # A fake camera whose pixels encode the state: cam 0 = episode, cam 1 = time.
    return jnp.stack([jnp.full((4, 4, 3), qpos[0]), jnp.full((4, 4, 3), qpos[1])]).astype(jnp.uint8)


def test_batch_frames_match_their_states_and_are_normalised():
    arrays = _arrays()
    spec = seq_lib.SequenceSpec(obs_horizon=2, pred_horizon=4, action_horizon=2)
    index = jnp.asarray(seq_lib.make_index(3, 10, spec))
    norms = {
        "proprio": norm_lib.fit_normalizer(arrays["obs"]["proprio"], batch_ndim=2),
        "action": norm_lib.fit_normalizer(arrays["action"], batch_ndim=2),
    }
    fn = make_sample_batch_fn(
        arrays, index, spec, norms, 16, {"proprio": "obs/proprio"}, render_fn=_render
    )
    batch = jax.jit(fn.fn)(fn.data, jax.random.key(0))
    rgb = np.asarray(batch["obs"]["rgb"])
    assert rgb.shape == (16, 2, 2, 4, 4, 3) and rgb.dtype == np.uint8
    proprio = np.asarray(norm_lib.unnormalize(norms["proprio"], batch["obs"]["proprio"]))
    # proprio = 10 t + e, so the rendered (episode, time) pixels must agree with it.
    np.testing.assert_allclose(
        10 * rgb[:, :, 1, 0, 0, 0] + rgb[:, :, 0, 0, 0, 0], proprio[..., 0], atol=1e-3
    )
    act = np.asarray(batch["action"])
    assert act.min() >= -1 - 1e-6 and act.max() <= 1 + 1e-6
    # Actions follow the obs window: action[0] is at the window's first step.
    first_t = np.asarray(norm_lib.unnormalize(norms["action"], batch["action"]))[:, 0, 0]
    np.testing.assert_allclose(first_t, rgb[:, 0, 1, 0, 0, 0], atol=1e-3)


def test_prerendered_frames_give_the_batches_of_rendering_in_the_step():
    arrays = _arrays()
    spec = seq_lib.SequenceSpec(obs_horizon=2, pred_horizon=4, action_horizon=2)
    index = jnp.asarray(seq_lib.make_index(3, 10, spec))
    norms = {"action": norm_lib.fit_normalizer(arrays["action"], batch_ndim=2)}
    # chunk=20 states: lax.map over 2 of the 3 episodes at a time, then the remainder.
    frames = render_stored_frames(_render, arrays["qpos"], chunk=20)
    assert frames.shape == (3, 10, 2, 4, 4, 3) and frames.dtype == jnp.uint8
    np.testing.assert_array_equal(frames[2, 7, 0], 2)  # cam 0 = episode
    np.testing.assert_array_equal(frames[2, 7, 1], 7)  # cam 1 = time
    np.testing.assert_array_equal(render_stored_frames(_render, arrays["qpos"]), frames)
    live = make_sample_batch_fn(arrays, index, spec, norms, 16, {}, render_fn=_render)
    cached = make_sample_batch_fn(dict(arrays, rgb=frames), index, spec, norms, 16, {},
                                  frame_key="rgb")  # fmt: skip
    a = jax.jit(live.fn)(live.data, jax.random.key(3))
    b = jax.jit(cached.fn)(cached.data, jax.random.key(3))
    np.testing.assert_array_equal(a["obs"]["rgb"], b["obs"]["rgb"])
    np.testing.assert_array_equal(a["action"], b["action"])
    with pytest.raises(ValueError, match="not both"):
        make_sample_batch_fn(arrays, index, spec, norms, 4, {}, render_fn=_render, frame_key="rgb")
    with pytest.raises(ValueError, match=r"\[E, T"):
        render_stored_frames(_render, arrays["qpos"][0, 0])


def test_missing_normaliser_is_reported():
    arrays = _arrays()
    spec = seq_lib.SequenceSpec(2, 4, 2)
    index = jnp.asarray(seq_lib.make_index(3, 10, spec))
    with pytest.raises(ValueError, match="proprio"):
        make_sample_batch_fn(arrays, index, spec, {"action": None}, 4, {"proprio": "obs/proprio"})


SHARDED = textwrap.dedent(
    """
    import jax, jax.numpy as jnp, numpy as np
    from mjxrobust import sharding
    mesh = sharding.make_mesh()
    assert mesh.devices.size == 4
    x = jnp.arange(32.0).reshape(8, 4)
    xs = sharding.shard_batch(x, mesh)
    assert len(xs.sharding.device_set) == 4
    w = sharding.replicate(jnp.ones((4, 2)), mesh)
    f = jax.jit(lambda a, b: (sharding.shard_batch(a * 2, mesh) @ b).sum())
    assert float(f(xs, w)) == float((x * 2 @ jnp.ones((4, 2))).sum())
    try:
        sharding.check_divisible(6, mesh, "batch_size")
    except ValueError as e:
        assert "multiple of the 4 devices" in str(e)
    else:
        raise AssertionError("no error")
    print("ok")
    """
)


def test_sharding_over_forced_host_devices():
    env = dict(
        os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu"
    )
    proc = subprocess.run([sys.executable, "-c", SHARDED], capture_output=True, text=True, env=env)
    assert proc.returncode == 0 and "ok" in proc.stdout, proc.stderr[-2000:]


def test_pad_batch_repeats_the_first_row_up_to_the_size():
    from mjxrobust.sharding import pad_batch

    x = jnp.arange(6).reshape(3, 2)
    np.testing.assert_array_equal(pad_batch(x, 5), [[0, 1], [2, 3], [4, 5], [0, 1], [0, 1]])
    assert pad_batch(x, 3) is x
