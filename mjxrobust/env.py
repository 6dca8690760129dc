"""The base of every MJX env here, and what ``train``/``eval`` may call on an env.

``MjxEnv`` owns what Push-T, insertion and the tabletop had each set up alone: the
MuJoCo model and its MJX copy (``model``; brax's name ``sys`` is an alias, which
brax's ``DomainRandomizationVmapWrapper`` swaps for a batched model), the control
step's substeps (``sim.advance``, so every quantity ``mjx.forward`` computes is at the
returned state), the cameras, rendering at a stored ``qpos`` and the nominal look.
An env subclasses it, calls ``init_sim`` in its constructor and writes ``reset``,
``step`` and ``observe``; what it knows of its task stays in it.

``BatchEnv`` is the protocol of what the library's other layers use of an env;
``check_env`` names what an object lacks, for a clear error where an env enters.
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar, Protocol, runtime_checkable

import jax
import mujoco
from brax.envs.base import Env, State
from mujoco import mjx

from mjxrobust import render as render_lib
from mjxrobust import sim


def substeps(timestep: float, control_dt: float) -> int:
    """Physics steps per control step; ``control_dt`` must be a multiple of ``timestep``."""
    n = round(control_dt / timestep)
    if n < 1 or abs(n * timestep - control_dt) > 1e-9:
        raise ValueError(
            f"control_dt {control_dt} must be a positive multiple of the physics step {timestep}"
        )
    return n


class MjxEnv(Env):
    """A brax ``Env`` over one MJX model (unbatched; vmap it or use brax's wrappers).

    Attributes (set by ``init_sim``):
      mj_model: the MuJoCo model.
      model: its MJX copy (``sys`` is the same object under brax's name).
      n_substeps: physics steps per control step.
      camera_names: [C] the cameras of ``obs["rgb"]``, in order.
      cameras: ``render.Cameras`` of them, or None when the env does not render.
    """

    # How ``metrics["coverage"]`` is computed, for an env that reports one.
    coverage_method: ClassVar[str | None] = None

    def init_sim(
        self,
        mj_model: mujoco.MjModel,
        control_dt: float,
        camera_names: tuple[str, ...],
        height: int,
        width: int,
        render: bool,
    ) -> None:
        """Sets the model, its substeps and (with ``render``) the cameras, without textures
        (flat shading: the nominal look, ``eval.bench env --textures`` draws them)."""
        self.mj_model = mj_model
        self.n_substeps = substeps(float(mj_model.opt.timestep), control_dt)
        self.model = mjx.put_model(mj_model)
        self.camera_names = tuple(camera_names)
        self.cameras = (
            render_lib.make_cameras(mj_model, self.camera_names, height, width, textures=False)
            if render
            else None
        )

    @property
    def sys(self) -> mjx.Model:
        """The MJX model under brax's name (``model``)."""
        return self.model

    @sys.setter
    def sys(self, value: mjx.Model) -> None:
        self.model = value

    @property
    def backend(self) -> str:
        return "mjx"

    def advance(self, data: mjx.Data, model: mjx.Model | None = None) -> mjx.Data:
        """One control step of physics towards ``data.ctrl`` (``sim.advance``) under
        ``model`` (default: the env's; an episode's own, e.g. physical factors)."""
        return sim.advance(self.model if model is None else model, data, self.n_substeps)

    def poses_at_qpos(self, data: mjx.Data, model: mjx.Model | None = None) -> mjx.Data:
        """``data`` with geom, site and (when rendering) camera poses at its ``qpos``:
        kinematics only, no collision pass."""
        model = self.model if model is None else model
        data = mjx.kinematics(model, data)
        return mjx.camlight(model, data) if self.cameras is not None else data

    def render(
        self,
        data: mjx.Data,
        variation: render_lib.RenderVariation,
        model: mjx.Model | None = None,
    ) -> render_lib.Frames:
        """The cameras' frames of ``data`` (its poses must be at its ``qpos``)."""
        if self.cameras is None:
            raise ValueError("this env was built with render=False; build it with render=True")
        return render_lib.render(
            self.model if model is None else model, data, self.cameras, variation
        )

    def render_qpos(
        self,
        qpos: jax.Array,
        variation: render_lib.RenderVariation,
        model: mjx.Model | None = None,
    ) -> render_lib.Frames:
        """The cameras' frames at generalised positions ``qpos`` (e.g. stored demo states:
        everything an env shows lives in its ``qpos``), under ``model`` (default: the
        env's)."""
        if self.cameras is None:
            raise ValueError("this env was built with render=False; build it with render=True")
        model = self.model if model is None else model
        data = self.poses_at_qpos(mjx.make_data(model).replace(qpos=qpos), model)
        return self.render(data, self.look_at(qpos, variation), model)

    def look_at(
        self, qpos: jax.Array, variation: render_lib.RenderVariation
    ) -> render_lib.RenderVariation:
        """The look of a state at ``qpos`` under ``variation``: ``variation`` itself unless
        the env's look depends on its state (the tabletop's task variations)."""
        del qpos
        return variation

    def default_variation(self, key: jax.Array) -> render_lib.RenderVariation:
        """The nominal look: the model's colours, default light, no camera offsets."""
        del key  # deterministic; perturbation suites sample their own
        return render_lib.default_variation(self.mj_model, len(self.camera_names))

    @abc.abstractmethod
    def observe(self, data: mjx.Data, info: dict[str, Any]) -> dict[str, jax.Array]:
        """The observation dict of a state (the env's own)."""


@runtime_checkable
class BatchEnv(Protocol):
    """What ``lab``, ``train`` and ``eval`` may use of an env (``MjxEnv`` provides it)."""

    config: Any
    mj_model: mujoco.MjModel
    model: mjx.Model
    n_substeps: int
    camera_names: tuple[str, ...]
    cameras: render_lib.Cameras | None

    @property
    def observation_size(self) -> dict[str, tuple[int, ...]]: ...

    @property
    def action_size(self) -> int: ...

    def reset(self, rng: jax.Array) -> State: ...

    def step(self, state: State, action: jax.Array) -> State: ...

    def observe(self, data: mjx.Data, info: dict[str, Any]) -> dict[str, jax.Array]: ...

    def render_qpos(
        self, qpos: jax.Array, variation: render_lib.RenderVariation
    ) -> render_lib.Frames: ...

    def default_variation(self, key: jax.Array) -> render_lib.RenderVariation: ...


@runtime_checkable
class TargetActions(Protocol):
    """An env whose demos store absolute targets that its action space is a function of
    (Push-T's ``action_mode``); training maps them with ``action_from_target``."""

    def action_from_target(self, qpos: jax.Array, target: jax.Array) -> jax.Array: ...


@runtime_checkable
class ProprioFromQpos(Protocol):
    """An env whose low-dim observation is a function of ``qpos`` alone, so training
    recomputes it from stored states for any observation mode (Push-T)."""

    def proprio_from_qpos(self, qpos: jax.Array) -> jax.Array: ...


@runtime_checkable
class PhysicalFactors(Protocol):
    """An env whose episodes may carry their own object sizes, frictions and masses
    (``mjxrobust.physics``; the tabletop): ``with_physics`` puts them in a reset state."""

    def with_physics(self, state: State, physics: Any) -> State: ...


_BATCH_ENV_NAMES = (
    "config", "mj_model", "model", "n_substeps", "camera_names", "cameras", "observation_size",
    "action_size", "reset", "step", "observe", "render_qpos", "default_variation",
)  # fmt: skip


def check_env(env: Any, where: str = "env") -> BatchEnv:
    """``env`` itself if it has what ``BatchEnv`` names, else a ``TypeError`` that lists
    what it lacks (e.g. a brax wrapper's inner env passed where the env is expected)."""
    names = [n for n in _BATCH_ENV_NAMES if not hasattr(env, n)]
    if names:
        raise TypeError(f"{where}: {type(env).__name__} lacks {', '.join(sorted(names))}")
    return env
