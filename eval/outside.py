"""Policies trained elsewhere: the protocol an outside policy meets to run on our suites.

An outside policy is named ``package.module:factory`` (``python -m eval.robustness
--policy mypkg.policies:make_policy --env pusht``). The factory is called once with a
``PolicyRequest`` (the env's name, its observation and action contract from
``envs.contract``, the actions per call the evaluation asks for, the device the
observations arrive on) and returns one of:

* ``JaxPolicy``: ``apply(params, obs, keys) -> actions``, a pure function traced into
  the batched rollout (one jit for the whole evaluation, as for our own runs);
* ``TorchPolicy``: ``module(obs) -> actions``, a callable on ``torch`` tensors, run on
  the host between compiled env chunks; the observations reach it through DLPack
  (``torch.from_dlpack`` on the JAX arrays, no copy on a GPU or a CPU) and its
  actions come back the same way (``jax.dlpack.from_dlpack``).

Either way ``obs`` is the env's observation dict with the batch and history axes
first, ``[B, To, ...]`` (dtypes and units as the contract states, e.g. Push-T's ``rgb``
uint8 ``[B, To, cameras, H, W, 3]``), and ``actions`` is ``[B, H, action_dim]`` float32
in the contract's units, aligned as Diffusion Policy aligns a chunk: ``actions[:, 0]``
belongs to the oldest observation of the window and ``actions[:, To-1 : To-1+Ta]``
are executed (``mjxrobust.policy_rollout``). Before any episode runs, ``load``
probes the policy once on a contract-shaped batch (random values within the stated
ranges) and stops with a message naming
the key and both shapes when its output does not fit (shape, dtype, NaN, range).

This module sits in ``eval`` because it joins the env contract (``envs``) to the
rollout (``mjxrobust``): ``mjxrobust`` knows no task and ``envs`` no learner, and
``lab.runs`` is the same kind of loader for our own run directories. PyTorch is
imported only when a torch policy is loaded (``pip install -e ".[torch]"``).
"""

from __future__ import annotations

import dataclasses
import importlib
import typing
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from envs import contract as contract_lib
from envs import registry
from mjxrobust.policy_rollout import ChunkSpec

# (params, obs {key: [B, To, ...]}, keys [B]) -> actions [B, H, Da]
JaxApply = Callable[[Any, dict[str, jax.Array], jax.Array], jax.Array]
# Policies in the probe batch: more than one, so a policy that drops the batch axis shows.
PROBE_BATCH = 2


@dataclasses.dataclass(frozen=True)
class PolicyRequest:
    """What a factory is given.

    Attributes:
      env: the registered env's name (``envs.registry``).
      contract: ``envs.contract.contract(env, **env_config)``: observation keys with
        shape (one env, no history), dtype, units, layout and range; the action's
        shape, units, frame and range; the control rate, the episode length, the
        env's config.
      action_horizon: actions of a chunk the evaluation wants executed per call
        (``--action-horizon``), or None to leave it to the policy.
      device: the torch device name the observations arrive on ("cpu", "cuda:0"), for
        a torch policy to put its module on.
    """

    env: str
    contract: dict[str, Any]
    action_horizon: int | None = None
    device: str = "cpu"


@dataclasses.dataclass(frozen=True)
class JaxPolicy:
    """A policy as a pure JAX function, traced into the rollout.

    Attributes:
      apply: ``(params, obs, keys) -> actions``: ``obs`` maps every observation key to
        ``[B, To, ...]``, ``keys`` are one PRNG key per env ``[B]`` (so an episode's
        noise does not depend on which others share its batch), and actions are
        ``[B, pred_horizon, action_dim]`` float32.
      params: the pytree passed as ``params`` (placed on the devices once).
      obs_horizon: To, observations per call (the newest last).
      pred_horizon: H, actions per call.
      action_horizon: Ta, actions executed per call (``actions[:, To-1 : To-1+Ta]``).
      name: the name in the reports (default: the factory's ``module.factory``).
    """

    apply: JaxApply
    params: Any = None
    obs_horizon: int = 1
    pred_horizon: int = 1
    action_horizon: int = 1
    name: str = ""

    framework: typing.ClassVar[str] = "jax"


@dataclasses.dataclass(frozen=True)
class TorchPolicy:
    """A policy as a callable on torch tensors, run between compiled env chunks.

    Attributes:
      module: ``module(obs) -> actions`` (an ``nn.Module`` or any callable): ``obs``
        maps every observation key to a tensor ``[B, To, ...]`` on ``request.device``
        that shares the rollout's memory (do not modify it in place), actions are a
        float32 tensor ``[B, pred_horizon, action_dim]`` on the same device (or a dict
        holding it under ``"action"``). Called under ``torch.inference_mode()``.
      obs_horizon, pred_horizon, action_horizon: To, H, Ta as for ``JaxPolicy``.
      seed: ``torch.manual_seed(seed)`` before the first policy call of every rollout
        batch, so a sampling policy (a diffusion head) gives the same results for the
        same arguments (later calls continue the stream: seeding costs ~0.1 ms a call).
      name: the name in the reports (default: the factory's ``module.factory``).
    """

    module: Callable[[dict[str, Any]], Any]
    obs_horizon: int = 1
    pred_horizon: int = 1
    action_horizon: int = 1
    seed: int = 0
    name: str = ""

    framework: typing.ClassVar[str] = "torch"


OutsidePolicy = JaxPolicy | TorchPolicy


@dataclasses.dataclass(frozen=True)
class LoadedOutside:
    """An outside policy, probed against its env's contract and ready to evaluate.

    Attributes:
      source: the ``module:factory`` string it was loaded from.
      name: the name in the reports.
      env_name: the registered env it runs on.
      env_config: the env config fields set for it (``--env-config``), as given.
      env: the env, built once.
      contract: the contract the factory was given.
      policy: what the factory returned (its ``action_horizon`` the one evaluated).
    """

    source: str
    name: str
    env_name: str
    env_config: dict[str, Any]
    env: Any
    contract: dict[str, Any]
    policy: OutsidePolicy

    @property
    def spec(self) -> ChunkSpec:
        """The receding-horizon schedule of the policy."""
        p = self.policy
        return ChunkSpec(p.obs_horizon, p.pred_horizon, p.action_horizon)

    def describe(self) -> dict[str, Any]:
        """The policy's entry in ``results.json`` (beside the runs' entries)."""
        return {"name": self.name, "run_dir": None, "source": self.source,
                "framework": self.policy.framework, "env_config": self.env_config,
                "obs_horizon": self.policy.obs_horizon,
                "pred_horizon": self.policy.pred_horizon,
                "action_horizon": self.policy.action_horizon,
                "obs_mode": getattr(self.env.config, "obs_mode", None),
                "checkpoint_step": None}  # fmt: skip


# -- the factory string -------------------------------------------------------------------


def load_factory(source: str) -> Callable[[PolicyRequest], OutsidePolicy]:
    """The callable named by ``package.module:factory`` (``factory`` may be dotted,
    ``module:Class.method``).

    Raises:
      ValueError: the string is not ``module:factory``, the module does not import, it
        has no such attribute, or the attribute is not callable; the message says which.
    """
    module_name, sep, attr = source.partition(":")
    if not sep or not module_name or not attr or ":" in attr:
        raise ValueError(
            f"--policy {source!r} is not 'package.module:factory' (a module path, one "
            "colon, the factory's name), e.g. 'mypkg.policies:make_policy'"
        )
    try:
        obj: Any = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        raise ValueError(
            f"--policy {source!r}: no module {err.name!r} to import (is its package "
            "installed, or its folder on PYTHONPATH?)"
        ) from None
    for i, part in enumerate(attr.split(".")):
        if not hasattr(obj, part):
            where = ".".join([module_name, *attr.split(".")[:i]])
            public = sorted(n for n in dir(obj) if not n.startswith("_"))
            raise ValueError(
                f"--policy {source!r}: {where} has no attribute {part!r}; it has: "
                f"{', '.join(public[:20])}{' ...' if len(public) > 20 else ''}"
            )
        obj = getattr(obj, part)
    if not callable(obj):
        raise ValueError(
            f"--policy {source!r}: {module_name}.{attr} is a {type(obj).__name__}, not "
            "callable; name a factory (request) -> JaxPolicy | TorchPolicy"
        )
    return obj


def parse_env_config(env_name: str, items: tuple[str, ...] | list[str]) -> dict[str, Any]:
    """``("obs_mode=state", "height=64")`` as config fields of env ``env_name``, each
    value converted to its field's type (bool, int, float, str, Literal).

    Raises:
      ValueError: an item is not ``field=value``, names no field, or its value does
        not convert.
    """
    cls = registry.spec(env_name).config_cls
    hints = typing.get_type_hints(cls)
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--env-config {item!r} is not field=value")
        if key not in hints:
            raise ValueError(f"--env-config {item!r}: {env_name} has no config field {key!r}; "
                             f"fields: {', '.join(sorted(hints))}")  # fmt: skip
        out[key] = _convert(hints[key], text, item)
    return out


def _convert(tp: Any, text: str, item: str) -> Any:
    if typing.get_origin(tp) is typing.Literal:
        if text not in typing.get_args(tp):
            raise ValueError(f"--env-config {item!r}: choose from {list(typing.get_args(tp))}")
        return text
    if tp is bool:
        if text.lower() not in ("true", "false", "1", "0"):
            raise ValueError(f"--env-config {item!r}: expected true or false")
        return text.lower() in ("true", "1")
    if tp in (int, float, str):
        try:
            return tp(text)
        except ValueError:
            raise ValueError(f"--env-config {item!r}: expected a {tp.__name__}") from None
    raise ValueError(f"--env-config {item!r}: a field of type {tp} cannot be set here")


def default_name(source: str) -> str:
    """A report name for ``module:factory``: ``module.factory`` (file-name safe)."""
    return source.replace(":", ".")


def torch_device() -> str:
    """The torch name of JAX's first device: where DLPack puts the observations."""
    d = jax.devices()[0]
    return f"cuda:{d.id}" if d.platform == "gpu" else d.platform


# -- loading and probing -----------------------------------------------------------------


def load(
    source: str,
    env_name: str,
    env_config: dict[str, Any] | None = None,
    action_horizon: int | None = None,
) -> LoadedOutside:
    """Builds the env, calls the factory with its contract and probes the policy once
    on a contract-shaped batch (``probe``): every error shows here, before an episode.

    Args:
      source: ``package.module:factory``.
      env_name: a registered env.
      env_config: env config fields to set (``parse_env_config``).
      action_horizon: overrides the policy's ``action_horizon`` when given.

    Raises:
      ValueError: a bad factory string, a factory that returns neither policy type,
        horizons that do not fit together, or outputs outside the contract.
    """
    env_config = dict(env_config or {})
    factory = load_factory(source)
    contract = contract_lib.contract(env_name, **env_config)
    request = PolicyRequest(env_name, contract, action_horizon, torch_device())
    policy = factory(request)
    if not isinstance(policy, JaxPolicy | TorchPolicy):
        raise ValueError(f"--policy {source!r} returned a {type(policy).__name__}; a factory "
                         "returns eval.outside.JaxPolicy or eval.outside.TorchPolicy")  # fmt: skip
    if action_horizon is not None:
        policy = dataclasses.replace(policy, action_horizon=action_horizon)
    name = policy.name or default_name(source)
    try:
        ChunkSpec(policy.obs_horizon, policy.pred_horizon, policy.action_horizon)
    except ValueError as err:
        raise ValueError(f"policy {name}: {err}") from None
    env = registry.make(env_name, **env_config)
    loaded = LoadedOutside(source, name, env_name, env_config, env, contract, policy)
    probe(loaded)
    return loaded


def probe_obs(
    contract: dict[str, Any], batch: int, obs_horizon: int, seed: int = 0
) -> dict[str, jax.Array]:
    """A contract-shaped observation batch ``{key: [batch, To, ...]}`` in each key's dtype,
    drawn uniformly over its stated range (U(-1, 1) where none is stated) with a fixed
    seed. Random rather than constant values: a constant batch puts every position on
    one point (Push-T's tool inside its block), where a good policy may well divide by
    zero; building the env's reset instead would compile it once more."""
    rng = np.random.default_rng(seed)
    out = {}
    for key, field in contract["observation"].items():
        lo, hi = field.get("range") or (-1.0, 1.0)
        shape = (batch, obs_horizon, *field["shape"])
        if np.issubdtype(np.dtype(field["dtype"]), np.integer):
            value = rng.integers(lo, hi, shape, endpoint=True)
        else:
            value = rng.uniform(lo, hi, shape)
        out[key] = jnp.asarray(value.astype(field["dtype"]))
    return out


def check_actions(actions: Any, loaded: LoadedOutside, batch: int) -> np.ndarray:
    """The policy's output as a host array, or ValueError naming the key and both shapes
    when it does not fit the contract (shape, dtype, NaN or inf, range)."""
    who = f"policy {loaded.name} ({loaded.source}) on {loaded.env_name}"
    key = "action"
    if isinstance(actions, Mapping):
        if key not in actions:
            raise ValueError(f"{who}: returned a dict with keys {sorted(actions)}; the actions "
                             f"go under {key!r}")  # fmt: skip
        actions = actions[key]
    if not hasattr(actions, "shape") or not hasattr(actions, "dtype"):
        raise ValueError(f"{who}: returned a {type(actions).__name__}; it must return the "
                         f"{key!r} array [B, H, action_dim]")  # fmt: skip
    c, p = loaded.contract["action"], loaded.policy
    want = (batch, p.pred_horizon, *c["shape"])
    got = tuple(int(n) for n in actions.shape)
    if got != want:
        raise ValueError(
            f"{who}: output {key!r} has shape {got}, the contract wants {want} = [batch "
            f"B={batch}, pred_horizon H={p.pred_horizon}, action {c['shape']}] ({c['units']}; "
            f"{c['frame']})"
        )
    dtype = str(actions.dtype).removeprefix("torch.")
    if dtype != c["dtype"]:
        raise ValueError(f"{who}: output {key!r} has dtype {dtype}, the contract wants "
                         f"{c['dtype']} (shape {want} is right)")  # fmt: skip
    host = np.asarray(_to_host(actions))
    if not np.isfinite(host).all():
        bad = int((~np.isfinite(host)).sum())
        raise ValueError(f"{who}: output {key!r} {got} holds {bad} NaN or inf value(s) on a "
                         "contract-shaped probe batch")  # fmt: skip
    rng = c.get("range")
    if rng is not None and (host.min() < rng[0] or host.max() > rng[1]):
        raise ValueError(
            f"{who}: output {key!r} {got} spans [{host.min():.4g}, {host.max():.4g}], outside "
            f"the contract's range [{rng[0]}, {rng[1]}] ({c['units']}; {c['frame']})"
        )
    return host


def _to_host(x: Any) -> Any:
    if type(x).__module__.startswith("torch"):
        return x.detach().cpu().numpy()
    return jax.device_get(x)


def probe(loaded: LoadedOutside) -> np.ndarray:
    """Calls the policy once on ``probe_obs`` of ``PROBE_BATCH`` envs, the way the rollout
    will call it, and checks its output (``check_actions``) and, for a torch policy, that
    it left its inputs unchanged and answered on their device; returns the actions
    [B, H, Da]."""
    p = loaded.policy
    obs = probe_obs(loaded.contract, PROBE_BATCH, p.obs_horizon)
    who = f"policy {loaded.name} ({loaded.source})"
    try:
        if isinstance(p, JaxPolicy):
            keys = jax.random.split(jax.random.key(0), PROBE_BATCH)
            out = jax.jit(p.apply)(p.params, obs, keys)
        else:
            before = {k: np.array(v) for k, v in obs.items()}
            out, views = torch_forward(p, obs, 1, 0)
    except Exception as err:  # the policy's own failure: say what it was given
        shapes = {k: f"{tuple(v.shape)} {v.dtype}" for k, v in obs.items()}
        raise ValueError(f"{who} failed on a contract-shaped batch {shapes}: "
                         f"{type(err).__name__}: {err}") from err  # fmt: skip
    if isinstance(p, TorchPolicy):
        for k, v in views.items():
            if not np.array_equal(v.cpu().numpy(), before[k]):
                raise ValueError(f"{who} modified its input {k!r} in place; the observations "
                                 "are views of the rollout's buffers: copy before changing "
                                 "them")  # fmt: skip
        action = out.get("action") if isinstance(out, Mapping) else out
        want = torch_device()
        device = str(getattr(action, "device", want))  # not a tensor: check_actions says so
        if device != want:
            raise ValueError(f"{who} returned its actions on {device}; the observations came "
                             f"on {want} (PolicyRequest.device): put the module there")  # fmt: skip
    return check_actions(out, loaded, PROBE_BATCH)


# -- the torch bridge ---------------------------------------------------------------------


def torch_forward(
    policy: TorchPolicy, obs: dict[str, jax.Array], batch_dims: int, call_index: int
) -> tuple[Any, dict[str, Any]]:
    """The torch policy's raw output on JAX observations, and the tensors it was given.

    Each leaf ``[*lead, To, ...]`` (``batch_dims`` leading axes, e.g. conditions and
    envs) becomes a torch tensor over the same memory (``torch.from_dlpack``: no copy,
    on a GPU as on a CPU), its leading axes flattened into one batch (a view).
    """
    import torch

    obs = jax.block_until_ready(obs)  # the env chunk that made them has finished
    views = {}
    for k, v in obs.items():
        t = torch.from_dlpack(v)
        views[k] = t.reshape(-1, *t.shape[batch_dims:])
    if call_index == 0:  # each rollout batch starts the stream anew
        torch.manual_seed(policy.seed)
    with torch.inference_mode():
        out = policy.module(views)
    return out, views


def torch_call(
    policy: TorchPolicy, batch_dims: int = 1
) -> Callable[[dict[str, jax.Array], int], jax.Array]:
    """``call(obs, call_index) -> actions``: the torch policy on JAX arrays through DLPack
    both ways (``torch_forward``, then ``jax.dlpack.from_dlpack``): actions
    ``[*lead, H, Da]`` sharing the output tensor's memory. The policy was probed
    (``probe``), so only the batch size is checked here, which reads no data."""

    def call(obs: dict[str, jax.Array], call_index: int) -> jax.Array:
        out, views = torch_forward(policy, obs, batch_dims, call_index)
        out = out["action"] if isinstance(out, Mapping) else out
        lead = next(iter(obs.values())).shape[:batch_dims]
        batch = next(iter(views.values())).shape[0]
        if out.shape[0] != batch:
            raise ValueError(f"policy {policy.name}: returned actions {tuple(out.shape)} for a "
                             f"batch of {batch} observations")  # fmt: skip
        return jax.dlpack.from_dlpack(out.reshape(*lead, *out.shape[1:]).contiguous())

    return call
