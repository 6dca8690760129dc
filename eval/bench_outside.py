"""Cost of a policy trained elsewhere: ``python -m eval.bench outside ...``.

One MLP (the same weights) as a JAX policy and as a PyTorch policy (``eval.outside``),
timed two ways on the current default device:

- ``call``: one policy call on a batch of observation histories, per batch size: the
  JAX MLP jitted (dispatch, compute, wait) against the torch MLP through
  ``eval.outside.torch_call`` (DLPack in, forward, DLPack out), and the bridge alone
  (a torch "policy" returning a slice of a fixed tensor, so only the handover and the
  host round trip are timed);
- ``rollout``: Push-T episodes (low-dim observation, no cameras) of ``--num-envs``
  envs, ``--steps`` steps at ``Ta`` actions per call: the JAX MLP traced into the one
  jitted rollout (``make_chunk_rollout``) against the torch MLP between compiled env
  chunks (``make_chunk_stepper`` + ``host_chunk_rollout``); the difference per call
  is what leaving the jit costs.

Each figure is the median of ``--repeats`` timed runs after a warm-up that compiles.
Example::

    python -m eval.bench outside --batch 16 256 4096 --num-envs 256 --steps 64
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import platform
import statistics
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from envs import registry
from eval import outside
from mjxrobust.policy_rollout import (
    ChunkSpec,
    host_chunk_rollout,
    make_chunk_rollout,
    make_chunk_stepper,
)
from mjxrobust.rollout import episode_keys


@dataclasses.dataclass(frozen=True)
class OutsideBench:
    """Per-call cost of a torch policy against a JAX policy of the same size.

    Attributes:
      batch: batch sizes (envs per call) of the ``call`` timings.
      hidden: hidden widths of the MLP (two layers of ``hidden`` units).
      obs_horizon: To, observations per call.
      pred_horizon: H, actions per call.
      action_horizon: Ta, actions executed per call in the rollout.
      num_envs: envs of the ``rollout`` timing (0 skips it).
      steps: env steps per rollout episode.
      repeats: timed runs per figure (the median is kept).
      out: JSON file to write.
    """

    batch: tuple[int, ...] = (16, 256, 4096)
    hidden: int = 256
    obs_horizon: int = 2
    pred_horizon: int = 16
    action_horizon: int = 8
    num_envs: int = 256
    steps: int = 64
    repeats: int = 20
    out: pathlib.Path = pathlib.Path("bench_results/outside.json")


OBS_DIM, ACTION_DIM = 6, 2  # Push-T's low-dim observation and its action


def mlp_weights(cfg: OutsideBench, seed: int = 0) -> dict[str, np.ndarray]:
    """Weights of the MLP ``To * 6 -> hidden -> hidden -> H * 2`` (float32)."""
    rng = np.random.default_rng(seed)
    sizes = [cfg.obs_horizon * OBS_DIM, cfg.hidden, cfg.hidden, cfg.pred_horizon * ACTION_DIM]
    w = {}
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        w[f"w{i}"] = (rng.normal(0, 1, (a, b)) / np.sqrt(a)).astype(np.float32)
        w[f"b{i}"] = np.zeros((b,), np.float32)
    return w


def jax_mlp(cfg: OutsideBench) -> outside.JaxPolicy:
    """The MLP as a ``JaxPolicy`` (actions 0.1 tanh(.), offsets within the contract)."""

    def apply(params, obs, keys):
        x = obs["proprio"].reshape(obs["proprio"].shape[0], -1)
        n = len(params) // 2
        for i in range(n):
            x = x @ params[f"w{i}"] + params[f"b{i}"]
            x = jnp.tanh(x) if i < n - 1 else 0.1 * jnp.tanh(x)
        return x.reshape(-1, cfg.pred_horizon, ACTION_DIM)

    params = jax.tree.map(jnp.asarray, mlp_weights(cfg))
    return outside.JaxPolicy(apply, params, cfg.obs_horizon, cfg.pred_horizon,
                             cfg.action_horizon, "mlp-jax")  # fmt: skip


def torch_mlp(cfg: OutsideBench, device: str) -> outside.TorchPolicy:
    """The same MLP as a ``TorchPolicy`` (``torch.nn.Sequential`` of ``Linear`` layers)."""
    import torch

    w = mlp_weights(cfg)
    n = len(w) // 2
    layers: list[Any] = []
    for i in range(n):
        lin = torch.nn.Linear(*w[f"w{i}"].shape)
        with torch.no_grad():
            lin.weight.copy_(torch.from_numpy(w[f"w{i}"].T.copy()))
            lin.bias.copy_(torch.from_numpy(w[f"b{i}"]))
        layers += [lin, torch.nn.Tanh()]
    net = torch.nn.Sequential(*layers).to(device).eval()
    h, da = cfg.pred_horizon, ACTION_DIM

    def module(obs):
        return 0.1 * net(obs["proprio"].flatten(1)).reshape(-1, h, da)

    return outside.TorchPolicy(module, cfg.obs_horizon, cfg.pred_horizon, cfg.action_horizon,
                               name="mlp-torch")  # fmt: skip


def torch_bridge_only(cfg: OutsideBench, device: str, batch: int) -> outside.TorchPolicy:
    """A torch "policy" that computes nothing: a slice of a fixed action tensor."""
    import torch

    fixed = torch.zeros(batch, cfg.pred_horizon, ACTION_DIM, device=device)
    return outside.TorchPolicy(lambda obs: fixed[: obs["proprio"].shape[0]], cfg.obs_horizon,
                               cfg.pred_horizon, cfg.action_horizon, name="bridge")  # fmt: skip


def _median_seconds(fn: Callable[[], Any], repeats: int) -> float:
    jax.block_until_ready(fn())  # warm-up: compiles
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_calls(cfg: OutsideBench, device: str) -> list[dict[str, Any]]:
    """Seconds per policy call of the JAX MLP, the torch MLP and the bridge alone."""
    jp, tp = jax_mlp(cfg), torch_mlp(cfg, device)
    apply = jax.jit(jp.apply)
    rows = []
    for b in cfg.batch:
        obs = {"proprio": jax.random.uniform(jax.random.key(b), (b, cfg.obs_horizon, OBS_DIM))}
        keys = jax.random.split(jax.random.key(0), b)
        torch_call = outside.torch_call(tp)
        bridge = outside.torch_call(torch_bridge_only(cfg, device, b))
        np.testing.assert_allclose(np.asarray(torch_call(obs, 0)),
                                   np.asarray(apply(jp.params, obs, keys)), atol=1e-5)  # fmt: skip
        rows.append({
            "batch": b,
            "jax_s": _median_seconds(lambda o=obs, k=keys: apply(jp.params, o, k), cfg.repeats),
            "torch_s": _median_seconds(lambda o=obs, c=torch_call: c(o, 1), cfg.repeats),
            "bridge_s": _median_seconds(lambda o=obs, c=bridge: c(o, 1), cfg.repeats),
        })  # fmt: skip
        print(rows[-1], flush=True)
    return rows


def bench_rollout(cfg: OutsideBench) -> dict[str, Any]:
    """Seconds per policy call of Push-T rollouts under the JAX and the torch MLP."""
    env = registry.make("pusht", obs_mode="state", render=False, action_mode="delta")
    spec = ChunkSpec(cfg.obs_horizon, cfg.pred_horizon, cfg.action_horizon)
    keys = episode_keys(0, "eval", 0, cfg.num_envs)
    jp, tp = jax_mlp(cfg), torch_mlp(cfg, outside.torch_device())
    one_jit = jax.jit(make_chunk_rollout(env, lambda o, k: jp.apply(jp.params, o, k), spec,
                                         cfg.steps, batched=True))  # fmt: skip
    start, execute = make_chunk_stepper(env, spec)
    start, execute = jax.jit(start), jax.jit(execute, static_argnums=2)
    call = outside.torch_call(tp)

    def host_loop():
        return host_chunk_rollout(start, execute, call, keys, spec, cfg.steps)

    calls = -(-cfg.steps // cfg.action_horizon)
    repeats = max(1, cfg.repeats // 4)
    jax_s = _median_seconds(lambda: one_jit(keys), repeats)
    torch_s = _median_seconds(host_loop, repeats)
    return {"env": "pusht (obs_mode=state, no cameras)", "num_envs": cfg.num_envs,
            "steps": cfg.steps, "policy_calls": calls, "jax_rollout_s": jax_s,
            "torch_rollout_s": torch_s, "jax_s_per_call": jax_s / calls,
            "torch_s_per_call": torch_s / calls,
            "extra_s_per_torch_call": (torch_s - jax_s) / calls}  # fmt: skip


def run_outside_bench(cfg: OutsideBench) -> dict[str, Any]:
    """Both timings; writes and returns the JSON-ready results."""
    import torch

    device = outside.torch_device()
    weights = mlp_weights(cfg)
    layers = [weights["w0"].shape[0], *(weights[f"w{i}"].shape[1] for i in range(3))]
    results: dict[str, Any] = {
        "benchmark": "outside",
        "mlp": {"layers": layers, "params": int(sum(v.size for v in weights.values()))},
        "device": jax.devices()[0].device_kind,
        "backend": jax.default_backend(),
        "torch_device": device,
        "torch_threads": torch.get_num_threads(),
        "jax": jax.__version__,
        "torch": torch.__version__,
        "python": platform.python_version(),
        "repeats": cfg.repeats,
        "calls": bench_calls(cfg, device),
    }
    if cfg.num_envs:
        results["rollout"] = bench_rollout(cfg)
        print(results["rollout"], flush=True)
    cfg.out.parent.mkdir(parents=True, exist_ok=True)
    cfg.out.write_text(json.dumps(results, indent=2) + "\n")
    return results
