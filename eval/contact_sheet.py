"""Contact sheet of The Colosseum's variations on the tabletop tasks, for human review.

``python -m eval.contact_sheet --env slide_block_to_target --out docs/pictures/colosseum/slide_block_to_target.png``
writes one PNG grid: one row per variation setting of the ``colosseum-factors``
suite (no variation, The Colosseum's 7 factors of DisDP Sec. 4.2 and, where the task's
config has one, receiver colour; Pumacay et al., 2024), one column per camera (DisDP's 0 left shoulder, 1 right shoulder, 2
wrist, 3 front), every image rendered at one reset state of the task (the arm at
rest, a random layout) with one draw of each factor. Several tasks (``--env`` with
several names; by default every registered tabletop task) share one tall sheet,
rows labelled by task. The factors' draws come from ``--seed``, so a sheet is
reproducible and another seed shows other draws.

``--suite libero-spatial`` (or ``libero-object``, ``libero-goal``) draws instead one
row per task of that LIBERO suite, each at one reset state in its nominal look, through
LIBERO's two cameras (0 agent view, 1 eye-in-hand), labelled by task and instruction::

    python -m eval.contact_sheet --suite libero-goal --resolution 128 \
        --out docs/pictures/libero/libero-goal.png

``--factor object-size`` (or another of ``lab.suites.PHYSICS_FACTORS`` that the task's
config lists) draws instead the nominal model, that physical factor
(``mjxrobust.physics``) at the two ends of its range and ``--draws`` episodes of it,
sorted by their draw, at one reset state (each episode's
scaled objects resting where it puts them), labelled by the draw::

    python -m eval.contact_sheet --env basketball_in_hoop --factor object-size \
        --resolution 128 --out docs/pictures/colosseum/object_size.png
"""

from __future__ import annotations

import dataclasses
import pathlib
import textwrap
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import tyro
from tqdm import tqdm

from envs import registry
from envs.tabletop import env as tabletop_env
from lab import cli, suites
from mjxrobust import viz

TILE_INCHES = 1.6  # each image's side in the sheet (160 px at the sheet's 100 dpi)


@dataclasses.dataclass(frozen=True)
class ContactSheetConfig:
    """One PNG of every Colosseum variation setting x camera, per tabletop task.

    Attributes:
      env: tabletop tasks to show (default: every registered tabletop task).
      out: the PNG to write (several tasks: one tall sheet).
      resolution: camera image side in pixels.
      seed: seed of the layout and of each factor's draw.
      suite: a LIBERO suite (``lab.suites.LIBERO_SUITE_TASKS``): one row per task of it
        at a reset state, nominal look, instead of the variation rows (``env`` unused).
      factor: a physical factor (``lab.suites.PHYSICS_FACTORS``): rows of the nominal
        model and ``draws`` episodes of that factor instead of the variation rows.
      draws: episodes of ``factor`` shown.
    """

    env: tuple[str, ...] = ()
    out: pathlib.Path = pathlib.Path("docs/pictures/colosseum/contact_sheet.png")
    resolution: int = 64
    seed: int = 0
    suite: str = ""
    factor: str = ""
    draws: int = 4

    def validate(self) -> None:
        """Raises ValueError on unknown or non-tabletop tasks and bad sizes."""
        if self.suite and self.suite not in suites.LIBERO_SUITE_TASKS:
            raise ValueError(
                f"--suite {self.suite!r}: not a LIBERO suite; suites: "
                f"{', '.join(suites.LIBERO_SUITE_TASKS)}"
            )
        if self.suite and self.env:
            raise ValueError("--suite draws its own tasks: give --suite or --env, not both")
        if self.factor and self.factor not in suites.PHYSICS_FACTORS:
            raise ValueError(
                f"--factor {self.factor!r}: not a physical factor; factors: "
                f"{', '.join(suites.PHYSICS_FACTORS)}"
            )
        if self.factor and (self.suite or not self.env or self.draws < 1):
            raise ValueError("--factor needs --env TASK (no --suite) and --draws >= 1")
        for name in self.env:
            if not issubclass(registry.spec(name).config_cls, tabletop_env.TabletopConfig):
                raise ValueError(
                    f"{name!r} is not a tabletop task; tabletop tasks: {', '.join(tabletop_tasks())}"
                )
        if self.resolution < 1:
            raise ValueError(f"resolution must be >= 1 pixel, got {self.resolution}")
        if self.out.suffix.lower() != ".png":
            raise ValueError(f"out must be a .png file, got {self.out}")


def tabletop_tasks() -> list[str]:
    """Registered tasks whose env is the tabletop env."""
    return [
        n for n in registry.names() if registry.spec(n).config_cls is tabletop_env.TabletopConfig
    ]


def reset_qpos(env: tabletop_env.Tabletop, key: jax.Array) -> jax.Array:
    """``qpos`` of a reset (``Tabletop.reset``): the arm at rest, a random task layout."""
    task_q = env.task.layout_qpos(env.task.sample_layout(key))
    return jnp.concatenate([jnp.asarray(env.rest_qpos), jnp.asarray(task_q, jnp.float32)])


def _geom_xpos(env: Any, qpos: Any) -> np.ndarray:
    """World geom centres [G, 3] at ``qpos`` (MuJoCo's kinematics on the host)."""
    data = mujoco.MjData(env.mj_model)
    data.qpos[:] = np.asarray(qpos)
    mujoco.mj_kinematics(env.mj_model, data)
    return np.array(data.geom_xpos)


def variation_rows(env: Any, key: jax.Array, qpos: Any = None) -> tuple[list[str], Any]:
    """The Colosseum's factors of the task (``suites.colosseum_variations``: no variation,
    DisDP's 7 factors and, where the task's config has one, receiver colour; every camera
    reliable, whatever cameras the env has): labels [N] and the N variations stacked into
    one ``RenderVariation`` [N, ...], condition i drawn with ``fold_in(key, i)``. Given
    the state ``qpos``, the distractors keep clear of the objects as they do in an
    evaluation."""
    rows = suites.colosseum_variations(env, suites.task_of(env), receiver=True)
    base = env.default_variation(key)
    num_cams = len(env.camera_names)
    xpos = None if qpos is None else _geom_xpos(env, qpos)
    drawn = [
        c.sample(jax.random.fold_in(key, i), base, num_cams, xpos)[0] for i, c in enumerate(rows)
    ]
    return [c.label for c in rows], jax.tree.map(lambda *x: jnp.stack(x), *drawn)


def render_rows(env: tabletop_env.Tabletop, seed: int) -> tuple[list[str], np.ndarray]:
    """Row labels [N] and images [N, C, H, W, 3] uint8 of one task's sheet."""
    k_layout, k_variation = jax.random.split(jax.random.key(seed))
    qpos = reset_qpos(env, k_layout)
    labels, variations = variation_rows(env, k_variation, qpos)
    env = suites.env_for(suites.colosseum_variations(env, suites.task_of(env)), env)
    render_fn = jax.jit(jax.vmap(lambda q, v: env.render_qpos(q, v).rgb, in_axes=(None, 0)))
    return labels, np.asarray(render_fn(qpos, variations))


def _draw_label(cond: suites.Condition, env: Any, physics: Any) -> str:
    """What one draw of a physical factor set, for the row's label."""
    values = []
    for f in cond.physics:
        if hasattr(f, "geom_ids"):  # ObjectSize: the scale of each body
            values += [float(physics.geom_scale[gs[0]]) for gs in f.geom_ids]
        elif hasattr(f, "targets"):  # ObjectFriction: each target's friction
            values += [float(physics.geom_friction[t[0], 0]) for t in f.targets]
        else:  # ObjectMass: each body's mass, kg
            values += [float(physics.body_mass[b]) for b in f.body_ids]
    return f"{cond.label} " + ", ".join(f"{v:.2f}" for v in dict.fromkeys(values))


def physics_rows(
    env: tabletop_env.Tabletop, factor: str, seed: int, draws: int
) -> tuple[list[str], np.ndarray]:
    """Row labels [3 + draws] and images [3 + draws, C, H, W, 3] uint8: one reset state
    under the nominal model, the physical ``factor`` at the low and the high end of its
    range, then ``draws`` episodes of it (sorted by their draw), in the nominal look."""
    task = suites.task_of(env)
    conds = {c.name: c for c in suites.physics_conditions(env, task)}
    if factor not in conds:
        raise ValueError(
            f"--factor {factor!r}: {task}'s Colosseum config lists "
            f"{sorted(conds) or 'no physical factors'}"
            + (f" ({suites.COLOSSEUM_PHYSICS_LEFT_OUT[task][factor]})"
               if factor in suites.COLOSSEUM_PHYSICS_LEFT_OUT.get(task, {}) else "")
        )  # fmt: skip
    k_layout, k_variation, k_physics = jax.random.split(jax.random.key(seed), 3)
    qpos = reset_qpos(env, k_layout)
    nominal, cond = env.nominal_physics(), conds[factor]
    drawn = [cond.sample_physics(jax.random.fold_in(k_physics, i), nominal) for i in range(draws)]
    labels = [_draw_label(cond, env, p) for p in drawn]
    order = sorted(range(draws), key=lambda i: labels[i])
    # the range's two ends (every entry of the factor at its low, then its high bound)
    ends = []
    for end in ("low", "high"):
        at_end = [dataclasses.replace(f, low=getattr(f, end), high=getattr(f, end))
                  for f in cond.physics]  # fmt: skip
        ends.append(
            dataclasses.replace(cond, physics=tuple(at_end)).sample_physics(k_physics, nominal)
        )
    end_labels = [
        f"{_draw_label(cond, env, e)} ({end} end)"
        for e, end in zip(ends, ("low", "high"), strict=True)
    ]
    rows = [nominal, *ends] + [drawn[i] for i in order]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *rows)
    variation = env.default_variation(k_variation)
    render_fn = jax.jit(
        jax.vmap(lambda p: env.render_qpos_under(qpos + p.qpos_offset, variation, p).rgb)
    )
    return ["Nominal", *end_labels] + [labels[i] for i in order], np.asarray(render_fn(stacked))


def task_row(env: tabletop_env.Tabletop, seed: int) -> np.ndarray:
    """Images [C, H, W, 3] uint8 of one reset state of the env's task in its nominal look
    (layout and look drawn from ``seed`` as ``Tabletop.reset`` draws them)."""
    k_layout, k_variation = jax.random.split(jax.random.key(seed))
    render_fn = jax.jit(lambda q, v: env.render_qpos(q, v).rgb)
    return np.asarray(render_fn(reset_qpos(env, k_layout), env.default_variation(k_variation)))


def suite_sheet(cfg: ContactSheetConfig, progress: bool = True) -> pathlib.Path:
    """``--suite``: a row per task of the LIBERO suite, labelled by task and instruction."""
    names = suites.LIBERO_SUITE_TASKS[cfg.suite]
    titles, frames = [], []
    for name in tqdm(names, unit="task", desc=f"contact sheet {cfg.suite}", disable=not progress):
        env = registry.make(name, height=cfg.resolution, width=cfg.resolution, render=True)
        suites.make_suite("libero-mask", env)  # LIBERO's two cameras, in their order
        frames.append(task_row(env, cfg.seed))
        titles.append(f"{name}\n" + textwrap.fill(env.instruction, 26))
    labels = ("0 agent view", "1 eye-in-hand")
    return viz.save_camera_grid(cfg.out, np.stack(frames), titles, labels, TILE_INCHES)


def contact_sheet(cfg: ContactSheetConfig, progress: bool = True) -> pathlib.Path:
    """Renders and writes the sheet; returns its path."""
    cfg.validate()
    if cfg.suite:
        return suite_sheet(cfg, progress)
    names = list(cfg.env) or tabletop_tasks()
    titles, frames, cameras = [], [], ()
    for name in tqdm(names, unit="task", desc="contact sheet", disable=not progress):
        env = registry.make(name, height=cfg.resolution, width=cfg.resolution, render=True)
        if cfg.factor:
            labels, images = physics_rows(env, cfg.factor, cfg.seed, cfg.draws)
        else:
            labels, images = render_rows(env, cfg.seed)
        titles += [f"{name}\n{label}" if len(names) > 1 else label for label in labels]
        frames.append(images)
        cameras = env.camera_names
    return viz.save_camera_grid(cfg.out, np.concatenate(frames), titles, cameras, TILE_INCHES)


def main() -> None:
    cfg = tyro.cli(ContactSheetConfig)
    with cli.error_tail():
        path = contact_sheet(cfg)
    print(f"contact sheet: {path}")


if __name__ == "__main__":
    main()
