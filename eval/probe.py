"""Linear probes of a trained run's camera representations: which state each one encodes.

``python -m eval.probe RUN_DIR`` takes states of the run's demonstration store, renders
the run's cameras there (the training scene, as the trainer does) and fits a ridge
regression from each representation to the stored state ``qpos`` (orientations as
what a camera can tell apart, :func:`state_targets`):

* every run: each camera's encoder features ``f_c``;
* disentangled runs (DisDP, DisBC): each camera's shared ``v_c`` and private ``u_c``
  embeddings (DisDP Eq. 5), and the shared embeddings averaged over the cameras.

Held-out R^2 per state coordinate says how much of that coordinate a linear read-out of
the representation recovers: DisDP Sec. 3.2 wants the shared embeddings to hold what
all views see and the private ones what only their own view sees. Whole episodes are
split into fitting (80%) and held-out (20%), so near-identical neighbouring frames
never sit on both sides. Coordinates that do not vary in the store are left out.

Writes ``probe.json``, ``probe.md`` (representations by coordinates) and ``probe.png``
to ``RUN_DIR/probe/`` (or ``--out``).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import tyro

from eval import inspect
from lab import cli, imitation, runs
from lab.policy import load_policy
from mjxrobust import sharding, viz

FIT_FRACTION = 0.8


@dataclasses.dataclass(frozen=True)
class ProbeConfig:
    """Linear probes of one trained imitation run.

    Attributes:
      run_dir: the run directory (``python -m train.imitation ... --run-dir``).
      out: where the files go (default ``RUN_DIR/probe``).
      states: states sampled from the store (split by episode into fit and held-out).
      ridge: ridge penalty on the standardised features (per fitting sample).
      task: the task whose store is probed (multi-task runs; default the first).
      chunk: states rendered and encoded at a time.
      seed: seed of the episode split and the state sample.
      checkpoint: checkpoint step to load (default: the latest).
    """

    run_dir: tyro.conf.Positional[pathlib.Path]
    out: pathlib.Path | None = None
    states: int = 2000
    ridge: float = 1e-3
    task: str = ""
    chunk: int = 256
    seed: int = 0
    checkpoint: int | None = None

    def validate(self) -> None:
        """ValueError on flags that cannot work."""
        if self.states < 10 or self.chunk < 1 or self.ridge < 0:
            raise ValueError("--states must be >= 10, --chunk >= 1 and --ridge >= 0")


def ridge_r2(
    x_fit: np.ndarray, y_fit: np.ndarray, x_test: np.ndarray, y_test: np.ndarray, ridge: float
) -> np.ndarray:
    """Held-out R^2 of a ridge regression, per target column.

    Features are standardised with the fitting set's mean and std (constant features
    dropped); targets are centred on the fitting mean. The weights solve
    ``(X^T X + ridge * n I) w = X^T y`` (``n`` fitting rows), and
    ``R^2 = 1 - sum (y - y_hat)^2 / sum (y - mean_test y)^2`` on the held-out rows.

    Args:
      x_fit, y_fit: [n, D] features and [n, T] targets to fit on.
      x_test, y_test: [m, D] and [m, T] held-out rows.
      ridge: penalty per fitting row (0: least squares).

    Returns:
      [T] R^2 (at most 1; negative when the fit is worse than the held-out mean).
    """
    x_fit, x_test = np.asarray(x_fit, np.float64), np.asarray(x_test, np.float64)
    y_fit, y_test = np.asarray(y_fit, np.float64), np.asarray(y_test, np.float64)
    mean, std = x_fit.mean(0), x_fit.std(0)
    keep = std > 1e-12
    a = (x_fit[:, keep] - mean[keep]) / std[keep]
    b = (x_test[:, keep] - mean[keep]) / std[keep]
    y_mean = y_fit.mean(0)
    gram = a.T @ a + ridge * len(a) * np.eye(a.shape[1])
    w = np.linalg.lstsq(gram, a.T @ (y_fit - y_mean), rcond=None)[0]
    pred = b @ w + y_mean
    residual = np.sum((y_test - pred) ** 2, axis=0)
    total = np.sum((y_test - y_test.mean(0)) ** 2, axis=0)
    return 1.0 - residual / np.maximum(total, 1e-12)


def cosine_geometry(x: np.ndarray) -> dict[str, Any]:
    """Mean cosines of ``[N, C, D]`` embeddings over the pairs the InfoNCE positives pull
    together: other cameras at the same state (``L_shared``, DisDP Eq. 10) and the same
    camera at other states (``L_private``, Eq. 11).

    A private embedding whose cosine to itself at other states is near 1 points one way
    whatever the state (what Eq. 11 asks for); any state it carries is in its norm or in
    small deviations, which the R^2 probe (on standardised features) still reads.

    Returns:
      ``{"cross_camera": mean over states and camera pairs c != c'`` (None for one
      camera), ``"cross_state": [C]`` per camera, mean over state pairs n != n'}.
    """
    n, c, _ = x.shape
    if n < 2:
        raise ValueError(f"need at least 2 states; got {n}")
    z = x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-12)
    z = z.astype(np.float64)
    # sum_{i != j} <z_i, z_j> = |sum_i z_i|^2 - sum_i |z_i|^2, with |z_i| = 1.
    per_state = np.sum(z, axis=1)
    cross_camera = None
    if c > 1:
        off_diag = np.sum(per_state**2, axis=-1) - c
        cross_camera = float(np.mean(off_diag / (c * (c - 1))))
    per_camera = np.sum(z, axis=0)
    cross_state = (np.sum(per_camera**2, axis=-1) - n) / (n * (n - 1))
    return {"cross_camera": cross_camera, "cross_state": cross_state.tolist()}


def representations(policy: Any, params: Any, rgb: jax.Array) -> dict[str, jax.Array]:
    """``{"f": [N, C, F]}``, plus ``"v"`` and ``"u"`` [N, C, D] for disentangled policies."""
    out = {"f": inspect.camera_features(policy, params, rgb)}
    if policy.disentangled:
        out["v"], out["u"] = inspect.shared_private_embeddings(policy, params, rgb)
    return out


def split_states(num_episodes: int, num_steps: int, states: int, seed: int):
    """``(fit, test)`` flat state indices ``e * T + t``: whole episodes on each side
    (``FIT_FRACTION`` of them fitting, at least one each), ``states`` in all, spread
    over each side's episodes in proportion."""
    if num_episodes < 2:
        raise ValueError("the probe needs a store of at least 2 episodes (fit and held-out)")
    rng = np.random.default_rng(seed)
    order = rng.permutation(num_episodes)
    n_fit = min(max(1, round(FIT_FRACTION * num_episodes)), num_episodes - 1)
    sides = []
    for episodes, share in ((order[:n_fit], FIT_FRACTION), (order[n_fit:], 1 - FIT_FRACTION)):
        flat = (episodes[:, None] * num_steps + np.arange(num_steps)).ravel()
        take = min(len(flat), max(1, round(share * states)))
        sides.append(np.sort(rng.choice(flat, take, replace=False)))
    return sides[0], sides[1]


def qpos_labels(env: Any, nq: int) -> list[str]:
    """A name per qpos coordinate: ``joint`` or ``joint[i]`` (``q[i]`` without a model)."""
    m = getattr(env, "mj_model", None)
    if m is None or m.nq != nq:
        return [f"q[{i}]" for i in range(nq)]
    labels = [f"q[{i}]" for i in range(nq)]
    width = {0: 7, 1: 4, 2: 1, 3: 1}  # free, ball, slide, hinge
    for j in range(m.njnt):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint{j}"
        adr, n = int(m.jnt_qposadr[j]), width[int(m.jnt_type[j])]
        for k in range(n):
            labels[adr + k] = name if n == 1 else f"{name}[{k}]"
    return labels


def state_targets(env: Any, qpos: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """The probe's targets from ``qpos [N, nq]`` and their names: every coordinate as
    stored (named by :func:`qpos_labels`), except orientations, which a camera sees
    only up to what leaves the picture unchanged:

    * a hinge joint without limits, as ``cos`` and ``sin`` of its angle. No read-out
      can follow the raw angle across its wrap: Push-T's block yaw is drawn from
      U(-pi, pi), and even features holding exactly (cos, sin) of it give the raw
      angle a held-out R^2 of only about 0.6 (the best linear fit 2 sin(yaw) explains
      2 of its variance pi^2/3);
    * the quaternion of a free or ball joint, as the first two columns of its rotation
      matrix (``R00 R10 R20 R01 R11 R21``): ``q`` and ``-q`` are the same orientation,
      and those six entries are continuous in it and fix it.
    """
    qpos = np.asarray(qpos)
    labels = qpos_labels(env, qpos.shape[1])
    m = getattr(env, "mj_model", None)
    special: dict[int, tuple[str, int]] = {}  # qpos address -> (kind, width replaced)
    if m is not None and m.nq == qpos.shape[1]:
        for j in range(m.njnt):
            kind, adr = int(m.jnt_type[j]), int(m.jnt_qposadr[j])
            if kind == int(mujoco.mjtJoint.mjJNT_HINGE) and not m.jnt_limited[j]:
                special[adr] = ("angle", 1)
            elif kind == int(mujoco.mjtJoint.mjJNT_FREE):
                special[adr + 3] = ("quat", 4)
            elif kind == int(mujoco.mjtJoint.mjJNT_BALL):
                special[adr] = ("quat", 4)
    columns, names, i = [], [], 0
    while i < len(labels):
        kind, width = special.get(i, ("raw", 1))
        if kind == "angle":
            columns += [np.cos(qpos[:, i]), np.sin(qpos[:, i])]
            names += [f"{labels[i]} cos", f"{labels[i]} sin"]
        elif kind == "quat":
            w, x, y, z = (qpos[:, i + k] for k in range(4))
            columns += [1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y),
                        2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)]  # fmt: skip
            base = labels[i].split("[")[0]
            names += [f"{base} R{r}{c}" for c in range(2) for r in range(3)]
        else:
            columns.append(qpos[:, i])
            names.append(labels[i])
        i += width
    return np.stack(columns, axis=1), names


def encode_states(run, env, qpos: np.ndarray, chunk: int) -> dict[str, np.ndarray]:
    """Renders ``qpos [N, nq]`` in the training scene and encodes the frames, ``chunk``
    states per call of one jitted function: ``{"f": [N, C, F], ...}``."""
    render_fn = imitation.training_render_fn(env)

    @jax.jit
    def encode(params, q):  # params as an argument, not baked into the program as constants
        rgb = jax.vmap(render_fn)(q)[:, : run.policy.num_cams]
        return representations(run.policy, params, rgb)

    parts = []
    for start in range(0, len(qpos), chunk):
        q = jnp.asarray(qpos[start : start + chunk], jnp.float32)
        out = jax.device_get(encode(run.params, sharding.pad_batch(q, chunk)))
        parts.append({k: v[: len(q)] for k, v in out.items()})
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def probe_rows(
    reps: dict[str, np.ndarray], targets: np.ndarray, fit: np.ndarray, test: np.ndarray,
    camera_names: list[str], ridge: float,
) -> list[dict[str, Any]]:  # fmt: skip
    """One row per representation: ``{"name", "dim", "r2": [T]}`` over the target columns."""
    named = []
    for c, cam in enumerate(camera_names):
        named.append((f"{cam} features", reps["f"][:, c]))
    if "v" in reps:
        for c, cam in enumerate(camera_names):
            named.append((f"{cam} shared", reps["v"][:, c]))
        for c, cam in enumerate(camera_names):
            named.append((f"{cam} private", reps["u"][:, c]))
        named.append(("shared, mean over cameras", reps["v"].mean(1)))
    return [
        {"name": name, "dim": int(x.shape[-1]),
         "r2": ridge_r2(x[fit], targets[fit], x[test], targets[test], ridge).tolist()}
        for name, x in named
    ]  # fmt: skip


def probe(cfg: ProbeConfig) -> dict[str, Any]:
    """Probes the run; writes the files and returns what ``probe.json`` holds.

    Raises:
      ValueError: bad flags, a directory that is not a run, a run without cameras, a
        task the run was not trained on, or a store of fewer than 2 episodes.
    """
    cfg.validate()
    run = load_policy(cfg.run_dir, cfg.checkpoint, kind="imitation")
    if run.policy.num_cams == 0:
        raise ValueError(f"{cfg.run_dir} is a '{run.config.obs_mode}' run without cameras")
    tasks = runs.run_tasks(run) or (run.config.data.env,)
    task = cfg.task or tasks[0]
    if task not in tasks:
        raise ValueError(f"{cfg.run_dir} was not trained on {task!r}; its tasks: {list(tasks)}")
    env = imitation.make_env(run.config, task)
    names = list(env.camera_names)[: run.policy.num_cams]
    store = imitation.load_demos(dataclasses.replace(run.config, data=dataclasses.replace(
        run.config.data, collect_if_missing=False)), task)  # fmt: skip
    qpos = np.asarray(store.steps["qpos"], np.float32)
    e, t = qpos.shape[:2]
    fit, test = split_states(e, t, cfg.states, cfg.seed)
    flat = qpos.reshape(e * t, -1)
    states = flat[np.concatenate([fit, test])]
    values, labels = state_targets(env, states)
    varies = values.std(0) > 1e-6
    reps = encode_states(run, env, states, cfg.chunk)
    targets = values[:, varies]
    local_fit, local_test = np.arange(len(fit)), len(fit) + np.arange(len(test))
    rows = probe_rows(reps, targets, local_fit, local_test, names, cfg.ridge)
    kinds = {"f": "features", "v": "shared", "u": "private"}
    geometry = {name: cosine_geometry(reps[k]) for k, name in kinds.items() if k in reps}
    result = {
        "run": run.name, "run_dir": str(run.run_dir), "checkpoint_step": run.step,
        "task": task, "representation": run.policy.representation.kind,
        "targets": [lab for lab, v in zip(labels, varies, strict=True) if v],
        "fit_states": len(fit), "test_states": len(test), "ridge": cfg.ridge,
        "episodes": int(e), "rows": rows, "cameras": names, "geometry": geometry,
    }  # fmt: skip
    out = cfg.out or run.run_dir / "probe"
    out.mkdir(parents=True, exist_ok=True)
    (out / "probe.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "probe.md").write_text(markdown(result))
    save_plot(result, out / "probe.png")
    return result


def markdown(result: dict[str, Any]) -> str:
    """The held-out R^2 table: representations (rows) by state coordinates and their mean."""
    head = ["representation", "dim", *result["targets"], "mean"]
    lines = [
        f"# Linear probes: {result['run']} (step {result['checkpoint_step']}, {result['task']})",
        "",
        f"Held-out R^2 of a ridge read-out of the stored state from each representation: "
        f"{result['fit_states']} states of {round(FIT_FRACTION * 100)}% of "
        f"{result['episodes']} episodes fitted, {result['test_states']} states of the "
        f"others held out; ridge {result['ridge']:g}.",
        "",
        "| " + " | ".join(head) + " |",
        "| " + " | ".join("---" for _ in head) + " |",
    ]
    for row in result["rows"]:
        r2 = row["r2"]
        cells = [row["name"], str(row["dim"]), *(f"{v:.3f}" for v in r2), f"{np.mean(r2):.3f}"]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", *geometry_markdown(result)]
    return "\n".join(lines) + "\n"


def geometry_markdown(result: dict[str, Any]) -> list[str]:
    """Lines of the mean-cosine table (``cosine_geometry``), one row per embedding kind."""
    cams = result["cameras"]
    head = ["embedding", "other cameras, same state", *(f"{c}, other states" for c in cams)]
    lines = [
        "Mean cosine similarity over the pairs that DisDP's InfoNCE positives pull "
        "together (Eq. 10: other cameras at the same state; Eq. 11: the same camera at "
        "other states); 1 means the embeddings of those pairs point the same way.",
        "",
        "| " + " | ".join(head) + " |",
        "| " + " | ".join("---" for _ in head) + " |",
    ]
    for kind, g in result["geometry"].items():
        cross = "-" if g["cross_camera"] is None else f"{g['cross_camera']:.3f}"
        lines.append("| " + " | ".join([kind, cross, *(f"{v:.3f}" for v in g["cross_state"])])
                     + " |")  # fmt: skip
    return lines


def save_plot(result: dict[str, Any], path: pathlib.Path) -> pathlib.Path:
    """Grouped bars: R^2 per state coordinate (groups) and representation (bars)."""
    plt = viz.pyplot()
    rows, targets = result["rows"], result["targets"]
    width = 0.8 / len(rows)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.2 * len(targets) + 2), 4.0))
    x = np.arange(len(targets))
    for i, row in enumerate(rows):
        ax.bar(x + (i - (len(rows) - 1) / 2) * width, np.clip(row["r2"], -0.1, 1.0), width,
               label=row["name"])  # fmt: skip
    ax.set_xticks(x, targets, rotation=30, ha="right")
    ax.set_ylim(-0.1, 1.0)
    ax.set_ylabel("held-out R^2")
    ax.set_title(f"linear probes: {result['run']}")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main() -> None:
    cfg = tyro.cli(ProbeConfig)
    with cli.error_tail():
        result = probe(cfg)
    print(markdown(result))


if __name__ == "__main__":
    main()
