"""Interpretability pictures of a trained imitation run: saliency, keypoints, embeddings.

``python -m eval.inspect RUN_DIR`` rolls the run's policy out for a few
episodes in its own env (nominal cameras, eval-split keys), keeps the camera
images the policy saw, and writes PNGs to ``RUN_DIR/inspect/`` (or ``--out``):

* ``saliency.png`` (DisDP Fig. 4): ``|d ||f_c|| / d image_c|`` for each camera
  ``c``'s encoder output ``f_c``, overlaid on that camera's image; one row per
  frame, one column per camera. For a frozen DINOv2 backbone the gradient is
  taken through the backbone (its ``stop_gradient`` only serves training).
* ``keypoints.png`` (DINOv2-DP Fig. 4): the expected ``(x, y)`` of every
  keypoint of each camera's spatial soft-argmax head, reprojected onto the
  image as coloured dots (one colour per keypoint index). For spatial-softmax
  CNNs and ResNets they are read from the network with flax's
  ``capture_intermediates``; for "dinov2" encoders from the projection head's
  soft-argmax over the ViT's patch grid (``FrozenDinoEncoder.keypoints``),
  mapped back through the resize to a multiple of 14. Skipped for encoders
  without such a head.
* ``embedding.png``: a 2-D projection of the per-camera encoder features of
  every recorded frame, coloured by camera; t-SNE when scikit-learn is
  importable, else PCA, as the title says.

Disentangled runs (DisDP, DisBC) also get:

* ``saliency_shared_private.png`` (DisDP Fig. 4): ``|d ||v_c|| / d image_c|``
  and ``|d ||u_c|| / d image_c|`` of camera ``c``'s shared and private
  embeddings; per frame a "shared" and a "private" row, one column per camera.
* ``embedding_shared_private.png`` (DisDP Fig. 5): all ``v`` and ``u`` of all
  recorded frames projected to 2-D together (UMAP when umap-learn is
  importable, else t-SNE, else PCA, as the title says), coloured by camera,
  shared embeddings as dots and private ones as crosses.

A ``python -m train.rl`` run (its ``config.json`` holds an "agent", not a
"policy") gets ``fused_latents.png`` instead, Fig. 5 of MVDeepMDP: the fused
latents over rollouts on every part type, by ``eval.inspect_rl`` with its own
flags (``--parts``, ``--episodes``, ``--steps``, ``--seed``, ``--out``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import pathlib
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import tyro

from lab import cli, runs
from lab.plots import ProjectFn, project_2d, save_figure
from lab.policy import load_policy
from mjxrobust import viz
from mjxrobust.agents.imitation.networks import PolicyNet, make_image_encoder
from mjxrobust.nets import projection
from mjxrobust.nets.cnn import flatten_leading
from mjxrobust.nets.spatial import SpatialSoftmax
from mjxrobust.policy_rollout import ChunkSpec, make_chunk_rollout
from mjxrobust.rollout import episode_keys


@dataclasses.dataclass(frozen=True)
class InspectConfig:
    """Interpretability pictures of one trained imitation run.

    Attributes:
      run_dir: the run directory (``python -m train.imitation ... --run-dir``).
      out: where the PNGs go (default ``RUN_DIR/inspect``).
      episodes: K episodes rolled out with the run's policy for the frames.
      steps: env steps per episode (kept short: the pictures need a few frames).
      frames: rows of the saliency and keypoint pictures, spread over all episodes.
      cameras: cameras to show, by name (default: all of the run's cameras).
      seed: seed of the eval-split episode keys.
      checkpoint: checkpoint step to load (default: the latest).
    """

    run_dir: tyro.conf.Positional[pathlib.Path]
    out: pathlib.Path | None = None
    episodes: int = 2
    steps: int = 48
    frames: int = 4
    cameras: tuple[str, ...] = ()
    seed: int = 0
    checkpoint: int | None = None

    def validate(self) -> None:
        """ValueError naming the flag to change."""
        for name in ("episodes", "steps", "frames"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name} must be >= 1, got {getattr(self, name)}")


# -- network pieces -----------------------------------------------------------------------


def _image_features(module: PolicyNet, obs: dict[str, jax.Array]) -> jax.Array:
    """The observation encoder's per-camera features [B, To, C, F] (proprio unused)."""
    return module.obs_encoder(obs)[0]


def _embeddings(module: PolicyNet, obs: dict[str, jax.Array]) -> tuple[jax.Array, jax.Array]:
    """A disentangled policy's shared and private embeddings ``(v, u)``, each [B, To, C, D]."""
    return module.encode_with_embeddings(obs)[1]


def _encoder_obs(policy: Any, rgb: jax.Array) -> dict[str, jax.Array]:
    """Encoder input for frames ``rgb [N, C, H, W, 3]``: To = 1, zero proprio.

    The proprio stream never reaches an image feature, so zeros change nothing.
    """
    obs = {"rgb": rgb[:, None]}
    if policy.proprio_dim > 0:
        obs["proprio"] = jnp.zeros((rgb.shape[0], 1, policy.proprio_dim), jnp.float32)
    return obs


def _patch_tokens_with_gradient(encoder: projection.FrozenDinoEncoder, images: jax.Array):
    """``FrozenDinoEncoder.patch_tokens`` without its ``stop_gradient``.

    A copy of that method's body; tests/test_inspect.py checks the forward values agree.
    """
    x, lead = flatten_leading(images[None] if images.ndim == 3 else images)
    lead = lead[1:] if images.ndim == 3 else lead
    size = projection.resolve_image_size(x.shape[1:3], encoder.image_size, encoder.vit.patch_size)
    tokens = encoder.backbone(projection.preprocess_images(x, size)).patch_tokens
    tokens = tokens.astype(jnp.float32)
    return tokens.reshape(*lead, *tokens.shape[1:])


def _backbone_gradient(next_fn, args, kwargs, context):
    if isinstance(context.module, projection.FrozenDinoEncoder) and (
        context.method_name == "patch_tokens"
    ):
        return _patch_tokens_with_gradient(context.module, *args, **kwargs)
    return next_fn(*args, **kwargs)


@contextlib.contextmanager
def gradient_through_frozen_backbones() -> Iterator[None]:
    """Lets pixel gradients pass the frozen DINOv2 ViT while tracing inside the block.

    The encoder's ``stop_gradient`` keeps the backbone out of training; a
    saliency map needs ``d feature / d pixel`` through it. Forward values are
    unchanged, and other encoders are unaffected.
    """
    with nn.intercept_methods(_backbone_gradient):
        yield


def camera_features(policy: Any, params: Any, rgb: jax.Array) -> jax.Array:
    """Per-camera encoder features of frames.

    Args:
      policy: the run's ``PolicyConfig``.
      params: the policy params.
      rgb: [N, C, H, W, 3] uint8, or float in [0, 1].

    Returns:
      [N, C, F] features, camera ``c`` from its own encoder ``cam{c}``.
    """
    feats = PolicyNet(policy).apply(
        {"params": params}, _encoder_obs(policy, rgb), method=_image_features
    )
    return feats[:, 0]


def shared_private_embeddings(
    policy: Any, params: Any, rgb: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Shared and private embeddings of the frames of a disentangled policy.

    Args:
      policy: the run's ``PolicyConfig`` (``representation == "disentangled"``).
      params: the policy params.
      rgb: [N, C, H, W, 3] uint8, or float in [0, 1].

    Returns:
      ``(v, u)``, each [N, C, D]: camera ``c``'s shared-head and private-head outputs.
    """
    v, u = PolicyNet(policy).apply(
        {"params": params}, _encoder_obs(policy, rgb), method=_embeddings
    )
    return v[:, 0], u[:, 0]


def _abs_input_gradient(norms_fn: Callable, rgb: jax.Array) -> jax.Array:
    """``max_rgb |d norms_fn(x_n)[...] / d x_n|`` per frame: [N, ..., C, H, W]."""
    images = jnp.asarray(rgb).astype(jnp.float32) / 255.0
    with gradient_through_frozen_backbones():
        jac = jax.vmap(jax.jacrev(norms_fn))(images)  # [N, ..., C, H, W, 3]
    return jnp.abs(jac).max(axis=-1)


def saliency_maps(policy: Any, params: Any, rgb: jax.Array) -> jax.Array:
    """Gradient saliency of every camera's feature norm w.r.t. every camera's pixels.

    DisDP Fig. 4: ``S[n, c, d] = max_rgb |d ||f_c(x_n)|| / d x_n[d]|``, the
    absolute input gradient (Simonyan et al., 2014) with images scaled to
    [0, 1]. The picture shows the diagonal ``c = d``; the off-diagonal blocks
    are zero because cameras share no encoder parameters. A frozen DINOv2
    backbone passes the gradient (``gradient_through_frozen_backbones``).

    Args:
      policy: the run's ``PolicyConfig``.
      params: the policy params.
      rgb: [N, C, H, W, 3] uint8 frames.

    Returns:
      [N, C (feature camera), C (image camera), H, W] float32.
    """

    def norms(frame):  # [C, H, W, 3] float -> [C]
        return jnp.linalg.norm(camera_features(policy, params, frame[None])[0], axis=-1)

    return _abs_input_gradient(norms, rgb)


def embedding_saliency_maps(policy: Any, params: Any, rgb: jax.Array) -> jax.Array:
    """Gradient saliency of the shared and the private embedding of every camera.

    DisDP Fig. 4: ``S[n, 0, c, d] = max_rgb |d ||v_c(x_n)|| / d x_n[d]|`` and
    ``S[n, 1, c, d]`` the same for the private ``u_c``, images in [0, 1]. The
    shared head has one set of weights for all cameras, but ``v_c`` is that head
    applied to camera ``c``'s own features, so the blocks ``c != d`` are zero.

    Args:
      policy: the run's ``PolicyConfig`` (disentangled).
      params: the policy params.
      rgb: [N, C, H, W, 3] uint8 frames.

    Returns:
      [N, 2 (shared, private), C (embedding camera), C (image camera), H, W] float32.
    """

    def norms(frame):  # [C, H, W, 3] float -> [2, C]
        v, u = shared_private_embeddings(policy, params, frame[None])
        return jnp.linalg.norm(jnp.stack([v[0], u[0]]), axis=-1)

    return _abs_input_gradient(norms, rgb)


def grid_to_pixels(
    points: jax.Array, grid_hw: tuple[int, int], image_hw: tuple[int, int]
) -> jax.Array:
    """Soft-argmax coordinates on a feature grid -> ``(column, row)`` pixels of the image.

    ``nets.spatial``'s convention puts cell ``j`` of a ``w``-cell axis at
    ``-1 + 2 j / (w - 1)`` (a singleton axis at 0), so ``j = (x + 1) / 2 (w - 1)``.
    A cell of stride ``s = W / w`` image pixels is centred at pixel ``(j + 1/2) s -
    1/2`` (pixel ``i`` spans ``[i - 1/2, i + 1/2]``, as ``imshow`` draws it). For a
    ViT the grid is the patch grid of the image resized to ``H' x W'`` (multiples
    of 14): patch ``j`` is centred at resized pixel edge-coordinate ``14 j + 7``,
    i.e. ``(14 j + 7) W / W' = (j + 1/2) W / w`` in the original image under
    ``jax.image.resize``'s half-pixel mapping, the same formula.

    Args:
      points: [..., 2] ``(x, y)`` in [-1, 1].
      grid_hw: (h, w) of the feature grid.
      image_hw: (H, W) of the shown image.

    Returns:
      [..., 2] ``(column, row)`` pixel positions.
    """
    out = []
    for axis, cells, pixels in ((0, grid_hw[1], image_hw[1]), (1, grid_hw[0], image_hw[0])):
        j = (points[..., axis] + 1) / 2 * (cells - 1)
        out.append((j + 0.5) * (pixels / cells) - 0.5)
    return jnp.stack(out, axis=-1)


def _is_captured(module: nn.Module, method_name: str) -> bool:
    # Keypoints are SpatialSoftmax outputs; conv outputs give each camera's map size.
    return method_name == "__call__" and isinstance(module, (SpatialSoftmax, nn.Conv))


def keypoints(policy: Any, params: Any, rgb: jax.Array) -> jax.Array | None:
    """Spatial soft-argmax keypoints of every camera, in image pixel coordinates.

    DINOv2-DP Fig. 4: the expected ``(x, y)`` of each keypoint map (in [-1, 1]
    over the final feature map, ``nets.spatial``'s convention) is mapped to
    the image by ``grid_to_pixels``. CNN and ResNet heads are read with
    ``capture_intermediates``, so the network files stay as they are; a
    "dinov2" encoder's come from ``FrozenDinoEncoder.keypoints`` on its patch grid.

    Args:
      policy: the run's ``PolicyConfig``.
      params: the policy params.
      rgb: [N, C, H, W, 3] uint8 frames.

    Returns:
      [N, C, K, 2] ``(column, row)`` pixel positions, or None when the encoder
      has no spatial-softmax head.
    """
    if policy.encoder.kind == "dinov2":
        return dino_keypoints(policy, params, rgb)
    _, state = PolicyNet(policy).apply(
        {"params": params},
        _encoder_obs(policy, rgb),
        method=_image_features,
        capture_intermediates=_is_captured,
        mutable=["intermediates"],
    )
    found = state["intermediates"]["obs_encoder"]
    out = []
    for c in range(policy.num_cams):
        leaves = jax.tree.leaves(found[f"cam{c}"])
        # The captures are conv maps [N, H', W', C'] and the head's [N, 2K] keypoints.
        kps = [x for x in leaves if x.ndim == 2]
        if len(kps) != 1:
            return None
        grid = tuple(min(x.shape[i] for x in leaves if x.ndim == 4) for i in (1, 2))
        kp = kps[0].reshape(rgb.shape[0], -1, 2)
        out.append(grid_to_pixels(kp, grid, rgb.shape[2:4]))
    return jnp.stack(out, axis=1)


def patch_grid(policy: Any, image_hw: tuple[int, int]) -> tuple[int, int]:
    """(h, w) patch grid a "dinov2" encoder sees images of ``image_hw`` on (after the resize)."""
    encoder = make_image_encoder(policy, "cam0")
    patch = encoder.vit.patch_size
    size = projection.resolve_image_size(tuple(image_hw), encoder.image_size, patch)
    return size[0] // patch, size[1] // patch


def dino_keypoints(policy: Any, params: Any, rgb: jax.Array) -> jax.Array:
    """The DINOv2 projection head's soft-argmax keypoints, in image pixel coordinates.

    Args:
      policy: the run's ``PolicyConfig`` (``encoder == "dinov2"``).
      params: the policy params (camera ``c``'s encoder under ``obs_encoder/cam{c}``).
      rgb: [N, C, H, W, 3] uint8 frames.

    Returns:
      [N, C, K, 2] ``(column, row)`` pixel positions (K = ViT width unless the head
      sets ``num_keypoints``).
    """
    image_hw = tuple(rgb.shape[2:4])
    grid = patch_grid(policy, image_hw)
    out = []
    for c in range(policy.num_cams):
        encoder = make_image_encoder(policy, f"cam{c}")
        kp = encoder.apply(
            {"params": params["obs_encoder"][f"cam{c}"]}, rgb[:, c], method="keypoints"
        )
        out.append(grid_to_pixels(kp, grid, image_hw))
    return jnp.stack(out, axis=1)


def shared_private_points(
    v: np.ndarray, u: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The points of the shared/private projection (DisDP Fig. 5) and their labels.

    Args:
      v: [M, C, D] shared embeddings; u: [M, C, D] private embeddings.

    Returns:
      ``(x [2 C M, D], camera [2 C M] int, shared [2 C M] bool)``: first every
      ``v`` (frame-major, then camera), then every ``u`` in the same order.
    """
    v, u = np.asarray(v), np.asarray(u)
    m, c, d = v.shape
    x = np.concatenate([v.reshape(-1, d), u.reshape(-1, d)])
    camera = np.tile(np.arange(c), 2 * m)
    shared = np.repeat([True, False], m * c)
    return x, camera, shared


# -- frames ------------------------------------------------------------------------------


def _rgb_record(state: Any, action: jax.Array) -> jax.Array:
    """Per-step record: the camera images the policy saw, [C, H, W, 3] uint8."""
    return state.obs["rgb"]


def rollout_frames(run: runs.LoadedRun, env: Any, cfg: InspectConfig) -> np.ndarray:
    """The run's policy on ``cfg.episodes`` eval-split episodes: frames [K, T, C, H, W, 3].

    One jitted, batched receding-horizon rollout (the same helper
    ``train.imitation`` evaluates with), nominal cameras.
    """
    p = run.policy
    spec = ChunkSpec(p.obs_horizon, p.pred_horizon, p.action_horizon)

    def episodes(params, keys):  # params an argument, not compiled in as constants
        act_fn = runs.make_run_act_fn(run, params)
        return make_chunk_rollout(env, act_fn, spec, cfg.steps, _rgb_record)(keys)

    _, _, rgb = jax.jit(episodes)(run.params, episode_keys(cfg.seed, "eval", 0, cfg.episodes))
    return np.swapaxes(np.asarray(rgb), 0, 1)


def pick_frames(num_episodes: int, num_steps: int, count: int) -> list[tuple[int, int]]:
    """``count`` (episode, step) pairs spread evenly over all recorded frames, in order."""
    flat = np.unique(np.linspace(0, num_episodes * num_steps - 1, count).round().astype(int))
    return [(int(i) // num_steps, int(i) % num_steps) for i in flat]


def camera_indices(names: Sequence[str], wanted: Sequence[str]) -> list[int]:
    """Indices of the ``--cameras`` names (all when empty); ValueError listing valid names."""
    if not wanted:
        return list(range(len(names)))
    unknown = [w for w in wanted if w not in names]
    if unknown:
        raise ValueError(f"--cameras {unknown} unknown; the run's cameras are {list(names)}")
    return [list(names).index(w) for w in wanted]


# -- pictures ----------------------------------------------------------------------------


def _image_grid(plt, n: int, c: int, scale: float = 2.2):
    fig, axes = plt.subplots(n, c, figsize=(scale * c, scale * n + 0.5), squeeze=False)
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
    return fig, axes


def _label(axes, row_titles: Sequence[str], camera_names: Sequence[str]) -> None:
    for j, name in enumerate(camera_names):
        axes[0, j].set_title(name, fontsize=9)
    for i, title in enumerate(row_titles):
        axes[i, 0].set_ylabel(title, fontsize=8)


def save_saliency(
    path: pathlib.Path,
    frames: np.ndarray,
    saliency: np.ndarray,
    row_titles: Sequence[str],
    camera_names: Sequence[str],
    title: str,
) -> pathlib.Path:
    """Saliency heat maps over dimmed camera images (DisDP Fig. 4).

    Args:
      path: PNG to write.
      frames: [N, C, H, W, 3] uint8.
      saliency: [N, C, H, W] per-camera saliency (each image scaled by its own max).
      row_titles: [N] labels; camera_names: [C] labels; title: figure title.
    """
    plt = viz.pyplot()
    n, c = frames.shape[:2]
    fig, axes = _image_grid(plt, n, c)
    for i in range(n):
        for j in range(c):
            s = saliency[i, j]
            # Per-image scaling: the picture shows where, not how much, a camera looks.
            s = s / s.max() if s.max() > 0 else s
            axes[i, j].imshow(frames[i, j], interpolation="nearest")
            axes[i, j].imshow(s, cmap="jet", alpha=0.5, interpolation="nearest", vmin=0, vmax=1)
    _label(axes, row_titles, camera_names)
    fig.suptitle(title, fontsize=9)
    return save_figure(fig, plt, path)


def save_keypoints(
    path: pathlib.Path,
    frames: np.ndarray,
    points: np.ndarray,
    row_titles: Sequence[str],
    camera_names: Sequence[str],
    title: str,
) -> pathlib.Path:
    """Spatial-softmax keypoints as coloured dots on the camera images (DINOv2-DP Fig. 4).

    Args:
      path: PNG to write.
      frames: [N, C, H, W, 3] uint8.
      points: [N, C, K, 2] ``(column, row)`` pixel positions; keypoint k has one colour.
      row_titles: [N] labels; camera_names: [C] labels; title: figure title.
    """
    plt = viz.pyplot()
    n, c = frames.shape[:2]
    num_kp = points.shape[2]
    colours = plt.get_cmap("hsv")(np.arange(num_kp) / max(num_kp, 1))
    fig, axes = _image_grid(plt, n, c)
    h, w = frames.shape[2:4]
    for i in range(n):
        for j in range(c):
            ax = axes[i, j]
            ax.imshow(frames[i, j], interpolation="nearest")
            ax.scatter(points[i, j, :, 0], points[i, j, :, 1], c=colours, s=18,
                       edgecolors="white", linewidths=0.5)  # fmt: skip
            # Fix the extent: a keypoint never leaves the image, but autoscale would pad.
            ax.set_xlim(-0.5, w - 0.5)
            ax.set_ylim(h - 0.5, -0.5)
    _label(axes, row_titles, camera_names)
    fig.suptitle(title, fontsize=9)
    return save_figure(fig, plt, path)


def save_embedding(
    path: pathlib.Path, points: np.ndarray, camera: np.ndarray, camera_names: Sequence[str],
    title: str, shared: np.ndarray | None = None,
) -> pathlib.Path:  # fmt: skip
    """Scatter of 2-D projected features coloured by camera (DisDP Fig. 5 style).

    Args:
      path: PNG to write.
      points: [M, 2] projected features.
      camera: [M] camera index (into ``camera_names``) of each point.
      camera_names: legend labels; title: figure title.
      shared: optional [M] bool: shared embeddings are drawn as dots, private ones
        as crosses, each camera in one colour.
    """
    plt = viz.pyplot()
    fig, ax = plt.subplots(figsize=(6.0, 5.0))
    for j, name in enumerate(camera_names):
        sel = camera == j
        if shared is None:
            ax.scatter(points[sel, 0], points[sel, 1], s=10, alpha=0.7, label=name)
            continue
        for kind, marker, keep in (("shared", "o", shared), ("private", "x", ~shared)):
            ax.scatter(points[sel & keep, 0], points[sel & keep, 1], s=12, alpha=0.7,
                       color=f"C{j}", marker=marker, label=f"{name} {kind}")  # fmt: skip
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=8)
    return save_figure(fig, plt, path)


# -- the command -------------------------------------------------------------------------


def inspect(cfg: InspectConfig) -> dict[str, pathlib.Path]:
    """Rolls out the run and writes its pictures; returns ``{picture: path}``.

    Raises:
      ValueError: bad flags, a directory that is not a run (or has no
        checkpoint), or a run without cameras.
    """
    cfg.validate()
    run = load_policy(cfg.run_dir, cfg.checkpoint, kind="imitation")
    if run.policy.num_cams == 0:
        raise ValueError(f"{cfg.run_dir} is a '{run.config.obs_mode}' run without cameras")
    env = runs.make_run_env(run)
    names = list(env.camera_names)[: run.policy.num_cams]
    camera_indices(names, cfg.cameras)  # a misspelt --cameras fails before the rollout
    return write_pictures(run, rollout_frames(run, env, cfg), names, cfg)


@dataclasses.dataclass(frozen=True)
class _Shown:
    """What every picture shares: frames, their labels, the cameras shown."""

    run: runs.LoadedRun
    video: np.ndarray  # [K, T, C, H, W, 3] uint8, all cameras
    frames: np.ndarray  # [N, C, H, W, 3] uint8, the picked frames, all cameras
    rows: list[str]  # [N] frame labels
    cams: list[int]  # indices of the cameras shown
    names: list[str]  # their names
    label: str  # the run, for titles
    out: pathlib.Path


def write_pictures(
    run: runs.LoadedRun,
    video: np.ndarray,
    camera_names: Sequence[str],
    cfg: InspectConfig,
    project_fn: ProjectFn | None = None,
) -> dict[str, pathlib.Path]:
    """Writes the pictures of recorded frames; returns ``{picture: path}``.

    Args:
      run: the loaded run.
      video: [K, T, C, H, W, 3] uint8 frames of K episodes (all the run's cameras).
      camera_names: [C] names of the run's cameras.
      cfg: the flags (``frames``, ``cameras``, ``seed``, ``out``).
      project_fn: ``(x [M, D], seed) -> (points [M, 2], method name)`` for the
        embedding pictures; None uses ``project_2d`` (UMAP first for shared/private).
    """
    cams = camera_indices(camera_names, cfg.cameras)
    picks = pick_frames(*video.shape[:2], cfg.frames)
    shown = _Shown(
        run=run,
        video=video,
        frames=np.stack([video[k, t] for k, t in picks]),
        rows=[f"ep {k}, t={t}" for k, t in picks],
        cams=cams,
        names=[camera_names[j] for j in cams],
        label=f"{run.name} ({run.policy.kind}, {run.policy.encoder.kind}, step {run.step})",
        out=cfg.out or run.run_dir / "inspect",
    )
    written = {"saliency": _write_saliency(shown)}
    kps = _write_keypoints(shown)
    if kps is not None:
        written["keypoints"] = kps
    plain_fn = project_fn or project_2d
    written["embedding"] = _write_embedding(shown, plain_fn, cfg.seed)
    if run.policy.disentangled:
        written["saliency_shared_private"] = _write_shared_private_saliency(shown)
        umap_fn = project_fn or functools.partial(project_2d, umap_first=True)
        written["embedding_shared_private"] = _write_shared_private_embedding(
            shown, umap_fn, cfg.seed
        )
    return written


def _write_saliency(s: _Shown) -> pathlib.Path:
    p, params = s.run.policy, s.run.params
    sal = np.asarray(jax.jit(saliency_maps, static_argnums=0)(p, params, s.frames))
    diag = np.arange(p.num_cams)
    own = sal[:, diag, diag]  # [N, C, H, W]
    return save_saliency(
        s.out / "saliency.png", s.frames[:, s.cams], own[:, s.cams], s.rows, s.names,
        f"{s.label}\n|d ||f_c|| / d image_c|, each image scaled to its max",
    )  # fmt: skip


def _write_keypoints(s: _Shown) -> pathlib.Path | None:
    p = s.run.policy
    kps = keypoints(p, s.run.params, jnp.asarray(s.frames))
    if kps is None:
        print(f"keypoints skipped: encoder pool '{p.encoder.pool}' has no soft-argmax")
        return None
    if p.encoder.kind == "dinov2":
        h, w = patch_grid(p, s.frames.shape[2:4])
        what = f"DINOv2 head's soft-argmax keypoints, {h}x{w} patch grid\n"
    else:
        what = "spatial soft-argmax keypoints "
    return save_keypoints(
        s.out / "keypoints.png", s.frames[:, s.cams], np.asarray(kps)[:, s.cams], s.rows,
        s.names, f"{s.label}\n{what}(one colour per keypoint)",
    )  # fmt: skip


def _all_frames(s: _Shown) -> np.ndarray:
    return s.video.reshape(-1, *s.video.shape[2:])  # [M, C, H, W, 3]


def _write_embedding(s: _Shown, project_fn: ProjectFn, seed: int) -> pathlib.Path:
    flat = _all_frames(s)
    fn = jax.jit(camera_features, static_argnums=0)
    feats = np.asarray(fn(s.run.policy, s.run.params, flat))[:, s.cams]  # [M, C', F]
    points, method = project_fn(feats.reshape(-1, feats.shape[-1]), seed)
    camera = np.tile(np.arange(len(s.cams)), feats.shape[0])
    what = "no shared/private split"
    if s.run.policy.disentangled:
        what = "shared/private embeddings: embedding_shared_private.png"
    return save_embedding(
        s.out / "embedding.png", points, camera, s.names,
        f"{s.label}\nper-camera encoder features ({what}), {len(flat)} frames\n{method}",
    )  # fmt: skip


def _write_shared_private_saliency(s: _Shown) -> pathlib.Path:
    p = s.run.policy
    sal = np.asarray(jax.jit(embedding_saliency_maps, static_argnums=0)(p, s.run.params, s.frames))
    diag = np.arange(p.num_cams)
    own = sal[:, :, diag, diag][:, :, s.cams]  # [N, 2, C', H, W]
    frames = np.repeat(s.frames[:, s.cams], 2, axis=0)  # rows: frame 0 shared, private, ...
    rows = [f"{r}\n{kind}" for r in s.rows for kind in ("shared v", "private u")]
    return save_saliency(
        s.out / "saliency_shared_private.png", frames, own.reshape(-1, *own.shape[2:]), rows,
        s.names, f"{s.label}\nshared |d ||v_c|| / d image_c|, private |d ||u_c|| / d image_c|"
        "\neach image scaled to its max",
    )  # fmt: skip


def _write_shared_private_embedding(s: _Shown, project_fn: ProjectFn, seed: int) -> pathlib.Path:
    flat = _all_frames(s)
    v, u = jax.jit(shared_private_embeddings, static_argnums=0)(s.run.policy, s.run.params, flat)
    x, camera, shared = shared_private_points(np.asarray(v)[:, s.cams], np.asarray(u)[:, s.cams])
    points, method = project_fn(x, seed)
    return save_embedding(
        s.out / "embedding_shared_private.png", points, camera, s.names,
        f"{s.label}\nshared v (dots) and private u (crosses) embeddings, {len(flat)} frames "
        f"x {len(s.cams)} cameras\n{method}", shared=shared,
    )  # fmt: skip


def main() -> None:
    from eval import inspect_rl  # RL runs have their own picture and flags

    if inspect_rl.rl_run_in(sys.argv[1:]):
        inspect_rl.main()
        return
    cfg = tyro.cli(InspectConfig)
    with cli.error_tail():
        written = inspect(cfg)
    for name, path in written.items():
        print(f"{name}: {path}")


if __name__ == "__main__":
    main()
