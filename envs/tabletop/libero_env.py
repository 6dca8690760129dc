"""LIBERO's env config and the experts' success over many episodes, batched: the
``python -m envs.tabletop.libero_env`` command (the tasks, scenes and experts are
``envs.tabletop.libero_scene``'s).

``LiberoConfig`` is the tabletop env's config with LIBERO's observation setup.
``measure_experts`` runs each task's scripted expert over N episodes, the tasks of one
scene in one compiled program (``scene_groups``), and the command writes the rows, the
docs' tables or a picture.
"""

from __future__ import annotations

import dataclasses
import pathlib
import time
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State

from envs.tabletop import libero_predicates as lp
from envs.tabletop import scene
from envs.tabletop.env import Tabletop, TabletopConfig
from envs.tabletop.libero_scene import (
    CONTROL_DT,
    EPISODE_STEPS,
    IMAGE_SIZE,
    SUITES,
    TASKS,
    LiberoTask,
    make_expert,
)


@dataclasses.dataclass(frozen=True)
class LiberoConfig(TabletopConfig):
    """The tabletop config with LIBERO's observation setup and DisDP's time limit:
    agent view and eye-in-hand at 128 x 128, 20 Hz control, 260 steps."""

    task: str = SUITES["libero_object"][0].name
    height: int = IMAGE_SIZE
    width: int = IMAGE_SIZE
    control_dt: float = CONTROL_DT
    episode_steps: int = EPISODE_STEPS


# -- measuring the experts ------------------------------------------------------------------


def scene_key(task: LiberoTask) -> tuple:
    """What a task's compiled reset and step depend on besides its goal and its expert:
    its MJCF (which collides only the handle or knob bar its goal moves with the gripper)
    and its placement plan less the file it came from. Tasks of one key share one
    compiled rollout (``compile_experts``): LIBERO-Goal's seven goals that move no joint
    (the pick-and-place ones and the push) are one scene, each of its three goals that
    open a drawer or turn the knob its own."""

    plan = task.plan
    rest = tuple(
        (f.name, np.asarray(v).tobytes() if isinstance(v, np.ndarray) else v)
        for f in dataclasses.fields(plan)
        if f.name != "problem"
        for v in (getattr(plan, f.name),)
    )
    xml = scene.build_xml(task.asset_xml(), task.body_xml())
    return xml, rest, task.goal.joints, getattr(task, "solver_iterations", None)


def scene_groups(names: Sequence[str]) -> list[tuple[str, ...]]:
    """``names`` grouped by ``scene_key``, each group and the groups in the order of
    their first task."""
    groups: dict[tuple, list[str]] = {}
    for n in names:
        groups.setdefault(scene_key(TASKS[n]), []).append(n)
    return [tuple(g) for g in groups.values()]


@dataclasses.dataclass(frozen=True)
class ExpertPrograms:
    """The compiled expert rollout pieces of the tasks of one scene (``scene_groups``)
    for a batch of ``batch`` episodes: one program for all of them, the task an input.

    Attributes:
      names: the registered tasks, in the order of the ``task`` index.
      batch: episodes per call.
      steps: the episode's step limit (LIBERO's 260).
      start: ``(keys [B], task [B] int32) -> (state, placement_ok [B])``: the reset
        states and whether the sampler found a free place for every object
        (``Env.reset`` splits its key into (layout, variation): the same layout key here).
      act: ``(state, keys [B], task [B] int32) -> state``: one expert action and env step
        of every episode.
      compile_seconds: the seconds building the env and compiling both took.
    """

    names: tuple[str, ...]
    batch: int
    steps: int
    start: Callable
    act: Callable
    compile_seconds: float


def _as_member(env, state: State, done: jax.Array, i: jax.Array, members) -> State:
    """``state`` of ``env`` (whose task is ``members[0]``) as the env of ``members[i]``
    builds it: the same physics (one ``scene_key``), that task's success, reward and
    object and target poses, and ``done`` latched on its success (``Tabletop._finish``
    on ``done``, the state's done before the step)."""
    q = env.task_q(state.pipeline_state.qpos)

    def branch(t):
        def member(q):
            success = t.success(q)
            return success, t.reward(success), t.object_pose(q), t.target_pose(q)

        return member

    success, reward, obj, target = jax.lax.switch(i, [branch(t) for t in members], q)
    done = jnp.maximum(done, jnp.maximum(success, state.metrics["truncated"]))
    return state.replace(
        reward=reward,
        done=done,
        metrics=dict(state.metrics, success=success),
        info=dict(state.info, object_pose=obj, target_pose=target),
    )


def compile_experts(names: Sequence[str], batch: int) -> ExpertPrograms:
    """``ExpertPrograms`` of the tasks ``names``, which must share a ``scene_key``,
    compiled ahead of time (no rendering). One task compiles its env's own reset and step;
    several compile the first one's, with each task's expert and goal (its success, reward
    and poses, ``_as_member``) chosen by the ``task`` input."""

    names = tuple(names)
    members = tuple(TASKS[n] for n in names)
    if len({scene_key(t) for t in members}) != 1:
        raise ValueError(f"{names}: not one scene (scene_groups); compile each group apart")
    t0 = time.perf_counter()
    env = Tabletop(LiberoConfig(task=names[0], render=False))
    if env.hold_ids is not None or env.release_ids is not None:
        raise ValueError(f"{names[0]}: success reads grasps; _as_member does not")
    laws = [make_expert(env, task=t) for t in members]

    def one_start(key, i):
        state = env.reset(key)
        if len(members) > 1:
            state = _as_member(env, state, jnp.zeros_like(state.done), i, members)
        return state, env.task.sample_layout(jax.random.split(key)[0]).ok

    def one_act(state, key, i):
        if len(members) == 1:
            return env.step(state, laws[0](state, key))
        action = jax.lax.switch(i, laws, state, key)
        return _as_member(env, env.step(state, action), state.done, i, members)

    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    task = jnp.zeros((batch,), jnp.int32)
    start_c = jax.jit(jax.vmap(one_start)).lower(keys, task).compile()
    act_c = jax.jit(jax.vmap(one_act)).lower(start_c.out_info[0], keys, task).compile()
    seconds = time.perf_counter() - t0
    return ExpertPrograms(names, batch, env.config.episode_steps, start_c, act_c, seconds)


def compile_expert(name: str, batch: int) -> ExpertPrograms:
    """``ExpertPrograms`` of task ``name`` alone."""
    return compile_experts((name,), batch)


def run_expert(
    programs: ExpertPrograms, episodes: int, seed: int = 0, start: int = 0, name: str = ""
) -> dict:
    """The expert's success on task ``name`` (one of ``programs.names``; the only one
    by default) over ``episodes`` episodes of the 260-step limit, ``batch`` at a time, the
    batch of episodes ``first ..`` drawn from ``fold_in(PRNGKey(seed), first)``,
    ``first`` counted from ``start`` (so runs of disjoint ranges add up to one larger
    measurement): a host loop of compiled steps that ends a batch
    once every episode in it is done (``done`` latches on success, so the rest of a
    finished batch changes nothing).

    Returns {task, suite, index, instruction, kind, seed, start, episodes, successes,
    success_rate, mean_steps_to_success, placement_ok (scenes whose sampler found a free
    place for every object)}.
    """
    if not name and len(programs.names) == 1:
        name = programs.names[0]
    if name not in programs.names:
        raise ValueError(f"task {name!r}: not one of these programs' {programs.names}")
    batch, task = programs.batch, TASKS[name]
    ids = jnp.full((batch,), programs.names.index(name), jnp.int32)
    successes, steps_to, placed = 0, [], 0
    for first in range(start, start + episodes, batch):
        n = min(batch, start + episodes - first)
        keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), first), batch)
        state, ok = programs.start(keys, ids)
        placed += int(np.asarray(ok)[:n].sum())
        first_success = np.full(batch, -1)
        for t in range(programs.steps):
            state = programs.act(state, keys, ids)
            s = np.asarray(state.metrics["success"]) > 0
            first_success = np.where((first_success < 0) & s, t + 1, first_success)
            if bool(np.asarray(state.done).all()):
                break
        won = first_success[:n] > 0
        successes += int(won.sum())
        steps_to.extend(first_success[:n][won].tolist())
    return {
        "task": name,
        "suite": task.suite,
        "index": task.index,
        "instruction": task.instruction,
        "kind": task.task_kind,
        "seed": seed,
        "start": start,
        "episodes": episodes,
        "successes": successes,
        "success_rate": successes / episodes,
        "mean_steps_to_success": float(np.mean(steps_to)) if steps_to else float("nan"),
        "placement_ok": placed,
    }


def measure_expert(
    name: str, episodes: int, seed: int = 0, batch: int = 50, start: int = 0
) -> dict:
    """``run_expert`` of task ``name`` over ``episodes`` episodes, ``batch`` at a time."""
    return run_expert(compile_expert(name, min(batch, episodes)), episodes, seed, start)


def measure_experts(
    names: Sequence[str],
    episodes: int,
    seed: int = 0,
    batch: int = 0,
    start: int = 0,
    workers: int = 8,
    progress: bool = True,
    on_row: Callable[[dict], None] | None = None,
) -> list[dict]:
    """``run_expert`` rows of every task of ``names``, in that order, each with the
    ``seconds`` its episodes took, the ``compile_seconds`` of its programs (shared by
    the tasks of one scene, ``scene_groups``) and the ``backend``. The scenes' programs
    compile ``workers`` at a time in threads (XLA compiles outside Python's lock), while
    the tasks compiled so far run, one after the other; ``batch`` 0 runs all of a task's
    episodes in one batch on an accelerator, 50 at a time on a CPU. ``on_row`` gets each
    row as it is measured (to keep partial results)."""
    from concurrent.futures import ThreadPoolExecutor

    from tqdm import tqdm

    unknown = [n for n in names if n not in TASKS]
    if unknown:
        raise ValueError(f"not LIBERO tasks: {unknown}; tasks: {', '.join(TASKS)}")
    if episodes < 1 or batch < 0 or workers < 1:
        raise ValueError(
            f"need --episodes >= 1, --batch >= 0, --workers >= 1; got {episodes}, {batch}, "
            f"{workers}"
        )
    batch = min(batch or (50 if jax.default_backend() == "cpu" else episodes), episodes)
    groups = scene_groups(names)
    rows: dict[str, dict] = {}
    bar = tqdm(total=len(names), unit="task", desc="LIBERO experts", disable=not progress)
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(compile_experts, g, batch) for g in groups]
        for future in futures:
            programs = future.result()
            for name in programs.names:
                bar.set_postfix_str(name)
                t0 = time.perf_counter()
                row = run_expert(programs, episodes, seed, start, name)
                row |= {"seconds": time.perf_counter() - t0, "backend": jax.default_backend(),
                        "compile_seconds": programs.compile_seconds}  # fmt: skip
                rows[name] = row
                if on_row is not None:
                    on_row(row)
                bar.update(1)
    bar.close()
    return [rows[n] for n in names]


def experts_markdown(rows: Sequence[dict]) -> str:
    """The experts' success as a markdown table, a row per task: its benchmark instruction,
    kind, success rate, successes / episodes and mean steps to success."""
    lines = [
        "| task | instruction | kind | success | successes / episodes | mean steps to success |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| `{r['task']}` | {r['instruction']} | {r['kind']} | {r['success_rate']:.3f} | "
            f"{r['successes']:,} / {r['episodes']:,} | {r['mean_steps_to_success']:.0f} |"
        )
    return "\n".join(lines) + "\n"


def expert_table(rows: list[dict]) -> dict[tuple[str, int], str]:
    """(suite, index) -> "rate (episodes, name)" of ``measure_expert`` results, the rows of
    one task (disjoint episode ranges) added up, for ``libero_predicates.tasks_markdown``."""
    total: dict[str, list[int]] = {}
    for r in rows:
        acc = total.setdefault(r["task"], [0, 0])
        acc[0] += r["successes"]
        acc[1] += r["episodes"]
    out = {}
    for name, (wins, n) in total.items():
        t = TASKS[name]
        out[(t.suite, t.index)] = f"{wins / n:.3f} ({n:,}, `{t.name}`)"
    return out


def chosen_tasks(suite: str, tasks: str) -> list[str]:
    """Registered names from the command line: ``--suite`` one of ``SUITES``, several
    comma-separated, or ``all``; ``--tasks`` indices into each (all by default) or
    registered names (``libero-goal-07``), which then stand alone."""
    picked = [t for t in tasks.split(",") if t]
    if picked and all(t in TASKS for t in picked):
        return picked
    suites = list(SUITES) if suite == "all" else suite.split(",")
    bad = [s for s in suites if s not in SUITES]
    if bad:
        raise ValueError(f"--suite {bad}: not one of {', '.join(SUITES)} or all")
    try:
        index = [int(t) for t in picked]
    except ValueError:
        raise ValueError(
            f"--tasks {tasks!r}: give task indices 0-9 or registered names ({', '.join(TASKS)})"
        ) from None
    return [SUITES[s][i].name for s in suites for i in (index or range(len(SUITES[s])))]


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m envs.tabletop.libero_env``: the experts' success, the docs' tables, or
    a picture."""
    import argparse
    import json

    p = argparse.ArgumentParser(description="LIBERO experts' success (measure_experts)")
    p.add_argument("--suite", default="libero_object", help="a suite, several (a,b) or all")
    p.add_argument(
        "--tasks", default="", help="comma-separated task indices or registered names; all"
    )
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--batch", type=int, default=0, help="0: all episodes at once (50 on CPU)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--start", type=int, default=0, help="index of the first episode")
    p.add_argument("--workers", type=int, default=8, help="tasks compiled at once")
    p.add_argument(
        "--out",
        default="",
        help="append one JSON line per task here; tasks it holds with the same --episodes, "
        "--seed and --start are reused, not measured again (a stopped run resumes)",
    )
    p.add_argument("--json", default="", help="write every task's row here, one JSON file")
    p.add_argument("--markdown", default="", help="write the rows' markdown table here")
    p.add_argument(
        "--table",
        default="",
        help="print docs/libero.md's table with these files' results (comma-separated)",
    )
    p.add_argument("--picture", default="", help="save both cameras of --tasks' first task here")
    args = p.parse_args(argv)
    names = chosen_tasks(args.suite, args.tasks)
    if args.picture:
        from PIL import Image

        env = Tabletop(LiberoConfig(task=names[0]))
        rgb = np.asarray(jax.jit(env.reset)(jax.random.PRNGKey(args.seed)).obs["rgb"])
        Image.fromarray(np.concatenate(list(rgb), axis=1)).save(args.picture)
        return
    if args.table:
        rows = []
        for path in args.table.split(","):
            with open(path) as f:
                rows.extend(json.loads(x) for x in f)
        print(lp.tasks_markdown(expert_table(rows)), end="")
        return

    def on_row(row: dict) -> None:
        print(json.dumps(row), flush=True)
        if args.out:
            with open(args.out, "a") as f:
                f.write(json.dumps(row) + "\n")

    done = {}
    if args.out and pathlib.Path(args.out).exists():
        same = (args.episodes, args.seed, args.start)
        for line in pathlib.Path(args.out).read_text().splitlines():
            r = json.loads(line)
            if (r["episodes"], r["seed"], r["start"]) == same and r["task"] in names:
                done[r["task"]] = r
        if done:
            print(f"reusing {len(done)} task(s) measured alike in {args.out}: {sorted(done)}")
    t0 = time.perf_counter()
    todo = [n for n in names if n not in done]
    measured = measure_experts(
        todo, args.episodes, args.seed, args.batch, args.start, args.workers, on_row=on_row
    ) if todo else []  # fmt: skip
    by_task = done | {r["task"]: r for r in measured}
    rows = [by_task[n] for n in names]
    summary = {
        "episodes": args.episodes,
        "seed": args.seed,
        "start": args.start,
        "backend": jax.default_backend(),
        "device": str(jax.devices()[0].device_kind),
        "seconds": time.perf_counter() - t0,
        "tasks": rows,
    }
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(summary, indent=2) + "\n")
    if args.markdown:
        pathlib.Path(args.markdown).write_text(experts_markdown(rows))


if __name__ == "__main__":
    main()
