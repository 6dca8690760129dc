"""Policies trained elsewhere (``eval.outside``): a JAX and a PyTorch policy defined here,
evaluated through ``eval.robustness --policy module:factory`` on tiny Push-T suites (CPU,
a few envs, short episodes), the contract probe's messages and the factory string's."""

from __future__ import annotations

import dataclasses
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import registry
from envs.pusht import expert as expert_lib
from eval import outside, robustness
from mjxrobust.rollout import episode_keys, make_rollout

# Push-T on its low-dimensional observation (tool xy, block xy, cos and sin yaw), no
# cameras, the block drawn near enough to the goal for the expert to finish in 80 steps.
STATE_ENV = ("obs_mode=state", "render=false", "block_range=0.06")
EXPERT_STEPS = 80
MODULE = __name__  # pytest imports this file as a top-level module, ``tests`` on sys.path


# -- policies from "elsewhere" -------------------------------------------------------------


def make_expert_policy(request: outside.PolicyRequest) -> outside.JaxPolicy:
    """A JAX policy: the env's scripted expert driven by the observation alone."""
    if request.contract["observation"]["proprio"]["shape"] != [6]:
        raise ValueError("the expert policy needs obs_mode=state")
    cfg, goal = expert_lib.ExpertConfig(), jnp.asarray([0.0, 0.0, jnp.pi / 4])  # the reset's
    delta = request.contract["config"]["action_mode"] == "delta"

    def apply(params, obs, keys):
        del params, keys
        p = obs["proprio"][:, -1]  # the newest observation [B, 6]
        tool, block = p[:, :2], jnp.stack([p[:, 2], p[:, 3], jnp.arctan2(p[:, 5], p[:, 4])], -1)
        target = jax.vmap(lambda b, t: expert_lib.expert_target(b, t, goal, cfg))(block, tool)
        return (target - tool if delta else target)[:, None]  # [B, H=1, 2]

    return outside.JaxPolicy(apply=apply, name="expert-jax")


# One MLP, three implementations: numpy (the reference), JAX and torch. The input is the
# proprio history [B, To, 6] flattened; the output a chunk [B, H, 2] of positions.
TO, H, TA, HIDDEN = 2, 4, 2, 16


def mlp_weights() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(7)
    return {"w1": rng.normal(0, 0.5, (TO * 6, HIDDEN)).astype(np.float32),
            "b1": rng.normal(0, 0.1, (HIDDEN,)).astype(np.float32),
            "w2": rng.normal(0, 0.5, (HIDDEN, H * 2)).astype(np.float32),
            "b2": rng.normal(0, 0.1, (H * 2,)).astype(np.float32)}  # fmt: skip


def numpy_mlp(w: dict[str, np.ndarray], proprio: np.ndarray) -> np.ndarray:
    x = proprio.reshape(proprio.shape[0], -1)
    y = np.tanh(np.tanh(x @ w["w1"] + w["b1"]) @ w["w2"] + w["b2"])
    return 0.2 * y.reshape(-1, H, 2)


def make_jax_mlp(request: outside.PolicyRequest) -> outside.JaxPolicy:
    def apply(params, obs, keys):
        x = obs["proprio"].reshape(obs["proprio"].shape[0], -1)
        y = jnp.tanh(jnp.tanh(x @ params["w1"] + params["b1"]) @ params["w2"] + params["b2"])
        return 0.2 * y.reshape(-1, H, 2)

    params = jax.tree.map(jnp.asarray, mlp_weights())
    return outside.JaxPolicy(apply, params, TO, H, TA, name="mlp-jax")


def make_torch_mlp(request: outside.PolicyRequest) -> outside.TorchPolicy:
    torch = pytest.importorskip("torch")

    class MLP(torch.nn.Module):
        def __init__(self):
            super().__init__()
            w = mlp_weights()
            self.l1, self.l2 = torch.nn.Linear(TO * 6, HIDDEN), torch.nn.Linear(HIDDEN, H * 2)
            with torch.no_grad():
                for layer, k in ((self.l1, "1"), (self.l2, "2")):
                    layer.weight.copy_(torch.from_numpy(w["w" + k].T.copy()))
                    layer.bias.copy_(torch.from_numpy(w["b" + k]))

        def forward(self, obs):
            x = obs["proprio"].flatten(1)
            return 0.2 * torch.tanh(self.l2(torch.tanh(self.l1(x)))).reshape(-1, H, 2)

    return outside.TorchPolicy(MLP().to(request.device), TO, H, TA, name="mlp-torch")


SEEN_RGB: list[np.ndarray] = []


def make_torch_camera_policy(request: outside.PolicyRequest) -> outside.TorchPolicy:
    """Holds the tool still and keeps, per call, each camera's mean pixel per env."""
    pytest.importorskip("torch")

    def module(obs):
        SEEN_RGB.append(obs["rgb"][:, -1].float().mean(dim=(2, 3, 4)).cpu().numpy())
        return obs["proprio"][:, -1:].repeat(1, 5, 1)  # [B, H=5, 2]: the tool's position

    return outside.TorchPolicy(module, pred_horizon=5, action_horizon=5, name="camera-probe")


def make_wrong_shape(request: outside.PolicyRequest) -> outside.JaxPolicy:
    return outside.JaxPolicy(lambda p, obs, keys: jnp.zeros((keys.shape[0], 4, 3)), None, 1, 4, 1)


def make_wrong_dtype(request: outside.PolicyRequest) -> outside.TorchPolicy:
    torch = pytest.importorskip("torch")
    return outside.TorchPolicy(lambda obs: torch.zeros(obs["proprio"].shape[0], 1, 2).double())


def make_nan(request: outside.PolicyRequest) -> outside.JaxPolicy:
    return outside.JaxPolicy(lambda p, obs, keys: jnp.full((keys.shape[0], 1, 2), jnp.nan))


def make_pixel_units(request: outside.PolicyRequest) -> outside.JaxPolicy:
    """Actions in gym-pusht's 512-pixel frame instead of metres: out of range."""
    return outside.JaxPolicy(lambda p, obs, keys: jnp.full((keys.shape[0], 1, 2), 256.0))


def make_in_place(request: outside.PolicyRequest) -> outside.TorchPolicy:
    def module(obs):
        obs["proprio"].add_(1.0)  # normalising in place
        return obs["proprio"][:, -1:, :2].clone()

    return outside.TorchPolicy(module)


def make_elsewhere(request: outside.PolicyRequest) -> outside.TorchPolicy:
    torch = pytest.importorskip("torch")  # "meta": a device that is not the observations'
    return outside.TorchPolicy(
        lambda obs: torch.zeros(obs["proprio"].shape[0], 1, 2, device="meta")
    )


def make_needs_pixels(request: outside.PolicyRequest) -> outside.TorchPolicy:
    return outside.TorchPolicy(lambda obs: obs["pixels"])


def make_not_a_policy(request: outside.PolicyRequest) -> dict:
    return mlp_weights()


NOT_A_FACTORY = 3


def _cfg(tmp_path, policies, **kw) -> robustness.RobustnessConfig:
    base = dict(policy=tuple(f"{MODULE}:{p}" for p in policies), env="pusht",
                env_config=STATE_ENV, suite="pusht-ood", episodes=2, seeds=1, steps=6,
                conditions=("nominal", "object-colour-drastic"), out=tmp_path / "out",
                plots=False)  # fmt: skip
    return robustness.RobustnessConfig(**{**base, **kw})


# -- the factory string and the env config --------------------------------------------


def test_factory_strings_that_name_no_factory_say_why():
    with pytest.raises(ValueError, match="not 'package.module:factory'"):
        outside.load_factory("mypkg.policies.make_policy")
    with pytest.raises(ValueError, match="no module 'no_such_pkg' to import"):
        outside.load_factory("no_such_pkg.policies:make_policy")
    with pytest.raises(ValueError, match=f"{MODULE} has no attribute 'make_polcy'; it has: "):
        outside.load_factory(f"{MODULE}:make_polcy")
    with pytest.raises(ValueError, match="NOT_A_FACTORY is a int, not callable"):
        outside.load_factory(f"{MODULE}:NOT_A_FACTORY")
    assert outside.load_factory(f"{MODULE}:make_nan") is make_nan
    assert outside.load_factory("eval.outside:JaxPolicy.__init__") is outside.JaxPolicy.__init__
    with pytest.raises(ValueError, match="returned a dict; a factory returns eval.outside"):
        outside.load(f"{MODULE}:make_not_a_policy", "pusht", {"obs_mode": "state"})


def test_env_config_items_become_typed_fields():
    got = outside.parse_env_config("pusht", ("obs_mode=state", "render=false", "height=16",
                                             "block_range=0.06"))  # fmt: skip
    assert got == {"obs_mode": "state", "render": False, "height": 16, "block_range": 0.06}
    with pytest.raises(ValueError, match="no config field 'heigth'"):
        outside.parse_env_config("pusht", ("heigth=16",))
    with pytest.raises(ValueError, match=r"choose from \['image', 'hybrid', 'state'\]"):
        outside.parse_env_config("pusht", ("obs_mode=low_dim",))
    with pytest.raises(ValueError, match="expected a int"):
        outside.parse_env_config("pusht", ("height=big",))
    with pytest.raises(ValueError, match="not field=value"):
        outside.parse_env_config("pusht", ("state",))


# -- the contract probe -----------------------------------------------------------------


def _load(name: str, **env):
    env = env or {"obs_mode": "state", "render": False}
    return outside.load(f"{MODULE}:{name}", "pusht", env)


def test_outputs_outside_the_contract_stop_before_any_episode():
    with pytest.raises(ValueError) as err:
        _load("make_wrong_shape")
    assert str(err.value) == (
        f"policy {MODULE}.make_wrong_shape ({MODULE}:make_wrong_shape) on pusht: output "
        "'action' has shape (2, 4, 3), the contract wants (2, 4, 2) = [batch B=2, "
        "pred_horizon H=4, action [2]] (metres; table frame; action_mode='absolute': the "
        "tip's (x, y) position target (the benchmark's); 'delta': its offset from the tip)"
    )
    with pytest.raises(ValueError, match=r"output 'action' \(2, 1, 2\) holds 4 NaN or inf"):
        _load("make_nan")
    with pytest.raises(ValueError, match=r"spans \[256, 256\], outside the contract's range "
                                         r"\[-0.256, 0.256\] \(metres"):  # fmt: skip
        _load("make_pixel_units")
    # A --action-horizon the chunk cannot hold.
    with pytest.raises(ValueError, match="pred_horizon must be >= obs_horizon - 1 \\+ "):
        outside.load(f"{MODULE}:make_jax_mlp", "pusht", {"obs_mode": "state"}, action_horizon=4)


def test_torch_outputs_and_inputs_are_checked_too():
    pytest.importorskip("torch")
    with pytest.raises(ValueError, match="output 'action' has dtype float64, the contract "
                                         r"wants float32 \(shape \(2, 1, 2\) is right\)"):  # fmt: skip
        _load("make_wrong_dtype")
    with pytest.raises(ValueError, match="modified its input 'proprio' in place"):
        _load("make_in_place")
    with pytest.raises(ValueError, match="returned its actions on meta; the observations came "
                                         "on cpu"):  # fmt: skip
        _load("make_elsewhere")
    with pytest.raises(ValueError, match=r"failed on a contract-shaped batch \{'proprio': "
                                         r"'\(2, 1, 6\) float32'\}: KeyError: 'pixels'"):  # fmt: skip
        _load("make_needs_pixels")


# -- evaluation through the interface ---------------------------------------------------


@pytest.mark.slow
def test_jax_policy_wrapping_the_expert_reaches_the_experts_success(tmp_path):
    cfg = _cfg(tmp_path, ["make_expert_policy"], episodes=6, steps=EXPERT_STEPS)
    result = robustness.robustness(cfg, progress=False)
    (entry,) = result["runs"]
    assert entry["name"] == "expert-jax" and entry["framework"] == "jax"
    assert entry["source"] == f"{MODULE}:make_expert_policy" and entry["run_dir"] is None
    # The expert itself, on the same episodes (keys split into reset and policy keys alike).
    env = registry.make("pusht", **outside.parse_env_config("pusht", STATE_ENV))
    rollout = jax.jit(make_rollout(env, registry.make_expert("pusht", env), EXPERT_STEPS,
                                   robustness.metrics_record))  # fmt: skip
    _, final, records = rollout(episode_keys(0, "eval", 0, 6))
    want = robustness.summarize_seed(
        jax.tree.map(np.asarray, robustness.episode_metrics("pusht", records, final))
    )
    assert 0 < want["success"] < 1  # some episodes finish within the 80 steps, not all
    for cond in ("nominal", "object-colour-drastic"):  # no cameras: the look changes nothing
        (got,) = entry["results"][cond]["per_seed"]
        assert got["success"] == want["success"] and got["success_ever"] == want["success_ever"]
        for k in ("final_coverage", "max_coverage", "mu2t"):
            assert got[k] == pytest.approx(want[k], abs=1e-4), (cond, k)
    table = (tmp_path / "out" / "table.md").read_text()
    assert "| Condition | expert-jax |" in table


def test_torch_mlp_gives_the_numpy_mlps_actions_through_dlpack():
    torch = pytest.importorskip("torch")
    loaded = _load("make_torch_mlp")
    proprio = jax.random.uniform(jax.random.key(1), (3, 5, TO, 6), minval=-0.2, maxval=0.2)
    call = outside.torch_call(loaded.policy, batch_dims=2)
    actions = call({"proprio": proprio}, 0)
    assert isinstance(actions, jax.Array) and actions.shape == (3, 5, H, 2)
    want = numpy_mlp(mlp_weights(), np.asarray(proprio).reshape(15, TO, 6)).reshape(3, 5, H, 2)
    np.testing.assert_allclose(np.asarray(actions), want, rtol=1e-5, atol=1e-6)
    # The observations reach torch without a copy: same buffer, flattened as a view.
    out, views = outside.torch_forward(loaded.policy, {"proprio": proprio}, 2, 0)
    assert views["proprio"].data_ptr() == proprio.unsafe_buffer_pointer()
    assert views["proprio"].shape == (15, TO, 6) and isinstance(out, torch.Tensor)
    # ... and the actions come back without one.
    tensor = torch.zeros(4, H, 2)
    assert jax.dlpack.from_dlpack(tensor).unsafe_buffer_pointer() == tensor.data_ptr()


def test_torch_and_jax_mlps_give_the_same_evaluation(tmp_path):
    pytest.importorskip("torch")
    cfg = _cfg(tmp_path, ["make_jax_mlp", "make_torch_mlp"], steps=10)
    result = robustness.robustness(cfg, progress=False)
    jax_run, torch_run = result["runs"]
    assert (jax_run["framework"], torch_run["framework"]) == ("jax", "torch")
    assert (torch_run["obs_horizon"], torch_run["pred_horizon"], torch_run["action_horizon"]) \
        == (TO, H, TA)  # fmt: skip
    for cond in cfg.conditions:
        a, b = jax_run["results"][cond]["mean"], torch_run["results"][cond]["mean"]
        assert set(a) == set(b)
        for k, v in a.items():
            assert b[k] == pytest.approx(v, abs=1e-4), (cond, k)
    timing = json.loads((tmp_path / "out" / "timing.json").read_text())["runs"]
    # 10 steps at Ta = 2: 5 policy calls, both conditions side by side in each call's
    # batch of 2 x 2 envs (a last partial chunk: tests/test_policy_rollout.py).
    assert timing["mlp-torch"]["host_loop"] == {"policy_calls_per_batch": 5,
                                                 "envs_per_policy_call": 4}  # fmt: skip
    assert "host_loop" not in timing["mlp-jax"]
    assert timing["mlp-torch"]["program_memory"]["temp"] > 0
    # Same arguments again: the same results.json, byte for byte.
    first = (tmp_path / "out" / "results.json").read_bytes()
    robustness.robustness(dataclasses.replace(cfg, policy=cfg.policy[1:],
                                              out=tmp_path / "again"), progress=False)  # fmt: skip
    again = json.loads((tmp_path / "again" / "results.json").read_text())
    assert again["runs"][0] == json.loads(first)["runs"][1]
    # --merge puts outside policies side by side as it does runs: the second output
    # posing as another policy.
    again["runs"][0]["name"] = "mlp-torch-again"
    (tmp_path / "again" / "results.json").write_text(json.dumps(again))
    merged = robustness.merge(robustness.RobustnessConfig(
        merge=(tmp_path / "out", tmp_path / "again"), out=tmp_path / "merged", plots=False
    ), progress=False)  # fmt: skip
    assert [r["name"] for r in merged["runs"]] == ["mlp-jax", "mlp-torch", "mlp-torch-again"]
    assert merged["runs"][2]["results"] == merged["runs"][1]["results"]
    assert "| Condition | mlp-jax | mlp-torch | mlp-torch-again |" in (
        (tmp_path / "merged" / "table.md").read_text()
    )


@pytest.mark.slow
def test_torch_policy_sees_the_conditions_camera_faults(tmp_path):
    pytest.importorskip("torch")
    SEEN_RGB.clear()
    cfg = _cfg(tmp_path, ["make_torch_camera_policy"], env_config=("height=16", "width=16"),
               suite="pusht-camera-mask", conditions=("nominal", "mask:scene"), steps=10,
               video=1)  # fmt: skip
    result = robustness.robustness(cfg, progress=False)
    assert len(SEEN_RGB) == 1 + 2  # the probe, then one call per 5 steps
    for seen in SEEN_RGB[1:]:
        # The batch is condition-major: nominal's 2 envs, then mask:scene's.
        assert seen.shape == (4, 2)
        assert (seen[:2] > 0).all() and (seen[2:, 0] == 0).all() and (seen[2:, 1] > 0).all()
        np.testing.assert_array_equal(seen[2:, 1], seen[:2, 1])  # the tool camera untouched
    (entry,) = result["runs"]
    assert entry["results"]["nominal"]["mean"]["success"] == 0.0  # the tool held still
    assert (tmp_path / "out" / "videos" / "camera-probe" / "mask_scene.gif").stat().st_size > 0


def test_policy_flags_parse_and_those_that_cannot_work_are_refused(tmp_path):
    import tyro

    argv = ["runs/a", "--policy", "a.b:f", "c:g", "--env", "pusht", "--env-config",
            "obs_mode=state", "render=false", "--action-horizon", "4", "--out", "rep"]  # fmt: skip
    cli = tyro.cli(robustness.RobustnessConfig, args=argv)
    assert (cli.run_dirs, cli.policy, cli.env_config, cli.action_horizon) == (
        (pathlib.Path("runs/a"),),
        ("a.b:f", "c:g"),
        ("obs_mode=state", "render=false"),
        4,
    )
    cfg = _cfg(tmp_path, ["make_jax_mlp"], out=None)
    with pytest.raises(ValueError, match="no run directory to write into: pass --out"):
        cfg.validate()
    with pytest.raises(ValueError, match="--tasks selects tasks"):
        _cfg(tmp_path, ["make_jax_mlp"], tasks=("close_box",)).validate()
    with pytest.raises(ValueError, match="--merge joins earlier outputs"):
        _cfg(tmp_path, ["make_jax_mlp"], merge=(tmp_path,)).validate()
    with pytest.raises(ValueError, match="--env-config and --action-horizon are for --policy"):
        robustness.RobustnessConfig(run_dirs=(tmp_path,), env_config=("height=16",)).validate()
    with pytest.raises(ValueError, match="give at least one run directory or --policy"):
        robustness.RobustnessConfig(out=tmp_path).validate()
    with pytest.raises(ValueError, match="suite .colosseum-mask. is for the tabletop tasks"):
        robustness.robustness(_cfg(tmp_path, ["make_jax_mlp"], suite="colosseum-mask",
                                   conditions=()), progress=False)  # fmt: skip
