"""eval.inspect_rl (Fig. 5 of MVDeepMDP): fused latents of a fresh rl-smoke agent on two part
types, the picture, and clear errors. The CLI on a trained run is in tests/test_rl_lab.py."""

from __future__ import annotations

import functools

import jax
import numpy as np
import pytest

from eval import inspect_rl
from lab import rl as rl_lab
from lab.configs import rl as rl_configs
from mjxrobust.agents.rl import learner

PARTS = (1, 4)  # 2 leads vs 4 in line: other models, other F/T readings and target depth


@pytest.fixture(scope="module")
def latents():
    """``(exp, agent, z, part)``: an untrained rl-smoke agent, 2 episodes x 6 steps per part."""
    exp = rl_configs.rl_smoke()
    env = rl_lab.make_env(exp)
    obs = {k: jax.ShapeDtypeStruct(shape, np.float32) for k, shape in env.observation_size.items()}
    init = functools.partial(learner.init, rl_lab.agent_config(exp), obs, env.action_size)
    agent = jax.jit(init)(jax.random.key(1))  # one compile: faster than eager on a CPU
    z, part = inspect_rl.collect_latents(exp, agent, PARTS, episodes=2, steps=6, seed=0,
                                         compile_options=rl_lab.FAST_COMPILE)  # fmt: skip
    return exp, agent, z, part


def test_latents_per_part_have_the_fused_shape_and_differ(latents):
    exp, agent, z, part = latents
    # gPoE: Dz = D; at most 2 episodes x 6 steps per part (fewer if an episode ends early).
    assert z.ndim == 2 and z.shape[1] == agent.spec.latent_size == exp.agent.encoder.latent_dim
    assert np.isfinite(z).all() and part.shape == (z.shape[0],)
    assert set(part.tolist()) == set(PARTS) and z.shape[0] <= 2 * 6 * len(PARTS)
    # Points come in ``parts`` order; the same initial poses on another part give other z.
    # (No episode ends in 6 steps from 20 mm, so the points pair up; float32 noise is ~1e-7,
    # the part type's effect through an untrained encoder ~1e-4.)
    n1 = int((part == 1).sum())
    assert (part[:n1] == 1).all() and (part[n1:] == 4).all() and 2 * n1 == len(part)
    assert np.abs(z[part == 1] - z[part == 4]).max() > 1e-5


def test_fused_latent_is_the_deterministic_actors_input(latents):
    _, agent, _, _ = latents
    obs = {k: np.random.default_rng(0).normal(size=(3, 6)).astype(np.float32)
           for k in ("proprio", "twist", "force")}  # fmt: skip
    z = jax.jit(inspect_rl.fused_latent)(agent, obs)
    mean, _ = jax.jit(agent.spec.actor.apply)({"params": agent.params["actor"]}, z)
    act = jax.jit(learner.act, static_argnums=3)(agent, obs, jax.random.key(2), True)
    np.testing.assert_allclose(np.tanh(mean), act, rtol=1e-5, atol=1e-6)


def test_picture_and_data_are_written(latents, tmp_path):
    import imageio.v3 as iio

    _, _, z, part = latents
    written = inspect_rl.write_picture(tmp_path, z, part, PARTS, "run (MVDeepMDP)", seed=0)
    img = iio.imread(written["fused_latents"])
    assert img.ndim == 3 and min(img.shape[:2]) >= 200 and img.std() > 0
    data = np.load(written["fused_latents_data"])
    assert data["points"].shape == (len(z), 2) and (data["part"] == part).all()


def test_bad_parts_and_run_dirs_are_reported(tmp_path):
    with pytest.raises(ValueError, match=r"--parts \[1, 9\].*unknown: \[9\]"):
        inspect_rl.InspectRLConfig(run_dir=tmp_path, parts=(1, 9)).validate()
    with pytest.raises(ValueError, match="distinct"):
        inspect_rl.check_parts((2, 2))
    with pytest.raises(ValueError, match="not an RL run directory"):
        inspect_rl.inspect_run(inspect_rl.InspectRLConfig(run_dir=tmp_path / "nope"))
    # The dispatch: an imitation config.json (a "policy") is not an RL run.
    (tmp_path / "config.json").write_text('{"policy": {}, "name": "smoke"}')
    assert not inspect_rl.is_rl_run(tmp_path) and not inspect_rl.rl_run_in([str(tmp_path)])
    (tmp_path / "config.json").write_text('{"agent": {}, "name": "rl-smoke"}')
    assert inspect_rl.rl_run_in(["--episodes", "2", str(tmp_path)])
