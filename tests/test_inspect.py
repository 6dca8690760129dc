"""Interpretability pictures: saliency per camera, keypoints, PCA, and the eval.inspect CLI."""

from __future__ import annotations

import functools
import shutil
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eval import inspect as inspect_lib
from lab import plots, runs
from mjxrobust.agents.imitation.networks import PolicyNet
from mjxrobust.nets import projection, vit


def _run(args, capsys):
    """``python -m eval.inspect ARGS`` in this process (``main()`` with ``sys.argv``); stdout.
    The launcher's subprocess pattern is covered by tests/test_robustness.py."""
    capsys.readouterr()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sys, "argv", [str(a) for a in args])
        inspect_lib.main()
    return capsys.readouterr().out


@pytest.fixture(scope="module")
def random_smoke_run(tmp_path_factory):
    """A run directory of the smoke preset's policy (beso, two 16 px cameras, CNN + spatial
    softmax) with random params: the saliency, keypoint and refusal tests check what holds
    for any params, so they need no training (the trained smoke run is the slow tier's)."""
    from lab import imitation
    from lab.configs.imitation import PRESETS

    policy = imitation.resolve(PRESETS["smoke"]())[0].policy
    return _write_run(tmp_path_factory.mktemp("smoke") / "smoke", policy)


@pytest.fixture(scope="module")
def loaded(random_smoke_run):
    return runs.load_run(random_smoke_run)


def _inspect_args(run_dir, out, *extra):
    return ["eval.inspect", str(run_dir), "--out", str(out), "--episodes", "2", "--steps", "8",
            "--frames", "3", *extra]  # fmt: skip


@pytest.mark.slow
def test_cli_writes_the_three_pictures(trained_run, tmp_path, capsys, compilation_cache):
    import imageio.v3 as iio

    tmp, run_dir = tmp_path, trained_run[1]
    # A persistent compilation cache lets the second run load the first one's rollout.
    with compilation_cache(tmp / "cache"):
        stdout = _run(_inspect_args(run_dir, tmp / "both"), capsys)
        _run(_inspect_args(run_dir, tmp / "tool", "--cameras", "tool"), capsys)
    assert "saliency:" in stdout and "embedding:" in stdout
    images = {n: iio.imread(tmp / "both" / f"{n}.png") for n in ("saliency", "keypoints")}
    images["embedding"] = iio.imread(tmp / "both" / "embedding.png")
    for name, img in images.items():
        assert img.ndim == 3 and img.shape[-1] in (3, 4), name
        assert min(img.shape[:2]) >= 200 and img.std() > 0, name
    # 3 frame rows x 2 camera columns: taller than wide.
    sal = images["saliency"]
    assert sal.shape[0] > sal.shape[1] and images["keypoints"].shape == sal.shape
    # One camera: same rows, one column, so the same height and a narrower picture.
    tool = iio.imread(tmp / "tool" / "saliency.png")
    assert tool.shape[0] == sal.shape[0] and tool.shape[1] < 0.7 * sal.shape[1]
    assert (tmp / "tool" / "embedding.png").stat().st_size > 0


def _frames(policy, n=2, seed=0):
    size = policy.image_size
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (n, policy.num_cams, size, size, 3), dtype=np.uint8)


def test_saliency_of_a_camera_is_zero_on_the_other_cameras_pixels(loaded):
    policy, params = loaded.policy, loaded.params
    frames = _frames(policy)
    sal = np.asarray(inspect_lib.saliency_maps(policy, params, jnp.asarray(frames)))
    assert sal.shape == (2, 2, 2, policy.image_size, policy.image_size)
    assert np.all(sal[:, 0, 1] == 0) and np.all(sal[:, 1, 0] == 0)
    assert np.all(sal[:, 0, 0].max(axis=(-2, -1)) > 0)
    assert np.all(sal[:, 1, 1].max(axis=(-2, -1)) > 0)

    # Independent oracle: the policy's own encode (observation tokens, step-major: camera
    # 0, camera 1, proprio), differentiated w.r.t. the float image of every camera.
    def norm_cam0(images):  # [1, C, H, W, 3] in [0, 1]
        obs = {"rgb": images[:, None], "proprio": jnp.zeros((1, 1, policy.proprio_dim))}
        tokens = PolicyNet(policy).apply({"params": params}, obs, method=PolicyNet.encode)
        return jnp.linalg.norm(tokens[0, 0])

    grad = jax.grad(norm_cam0)(jnp.asarray(frames[:1], jnp.float32) / 255.0)[0]
    assert np.all(np.asarray(grad[1]) == 0)
    np.testing.assert_allclose(np.abs(grad[0]).max(axis=-1), sal[0, 0, 0], rtol=1e-5, atol=1e-7)


def test_keypoints_lie_on_the_image_and_follow_the_head(loaded):
    policy, params = loaded.policy, loaded.params
    frames = _frames(policy, n=3, seed=1)
    kps = np.asarray(inspect_lib.keypoints(policy, params, jnp.asarray(frames)))
    assert kps.shape == (3, policy.num_cams, policy.encoder.num_keypoints, 2)
    assert np.all(kps >= -0.5) and np.all(kps <= policy.image_size - 0.5)
    # Different images move the keypoints; the same image twice gives the same ones.
    assert not np.allclose(kps[0], kps[1])
    again = inspect_lib.keypoints(policy, params, jnp.asarray(frames[:1]))
    np.testing.assert_allclose(np.asarray(again)[0], kps[0], rtol=1e-5, atol=1e-5)


def test_no_keypoints_for_a_flatten_head(loaded):
    policy = loaded.policy.replace(encoder_pool="flatten")
    frames = jnp.asarray(_frames(policy, n=1))
    params = PolicyNet(policy).init(
        jax.random.key(0), {"rgb": frames[:, None], "proprio": jnp.zeros((1, 1, policy.proprio_dim))},
        method=inspect_lib._image_features,
    )["params"]  # fmt: skip
    assert inspect_lib.keypoints(policy, params, frames) is None


def test_pca_of_points_on_a_line():
    # x = t v + m: the first principal axis is v, so the first coordinate is +-(t - mean t)
    # |v| and the second is 0.
    t = np.linspace(-2.0, 3.0, 11)
    v, m = np.array([3.0, 4.0, 0.0]), np.array([1.0, -1.0, 2.0])
    proj = plots.pca_2d(t[:, None] * v + m)
    assert proj.shape == (11, 2)
    np.testing.assert_allclose(np.abs(proj[:, 0]), np.abs((t - t.mean()) * 5.0), atol=1e-9)
    np.testing.assert_allclose(proj[:, 1], 0.0, atol=1e-9)
    assert plots.pca_2d(np.ones((4, 1))).shape == (4, 2)


def test_frame_picks_and_camera_names():
    # Flat indices linspace(0, 15, 3) = 0, 7.5, 15 round (half to even) to 0, 8, 15.
    assert inspect_lib.pick_frames(2, 8, 3) == [(0, 0), (1, 0), (1, 7)]
    assert inspect_lib.pick_frames(1, 2, 5) == [(0, 0), (0, 1)]
    assert inspect_lib.camera_indices(["scene", "tool"], ()) == [0, 1]
    assert inspect_lib.camera_indices(["scene", "tool"], ("tool",)) == [1]
    with pytest.raises(ValueError, match="scene"):
        inspect_lib.camera_indices(["scene", "tool"], ("wrist",))


def test_bad_run_dirs_and_flags_are_reported(random_smoke_run, tmp_path):
    run_dir = random_smoke_run
    with pytest.raises(ValueError, match="not a run directory"):
        inspect_lib.inspect(inspect_lib.InspectConfig(run_dir=tmp_path / "nope"))
    empty = tmp_path / "runs" / "empty"
    (empty / "checkpoints").mkdir(parents=True)
    shutil.copy(run_dir / "config.json", empty / "config.json")
    with pytest.raises(ValueError, match="holds no checkpoint"):
        inspect_lib.inspect(inspect_lib.InspectConfig(run_dir=empty))
    with pytest.raises(ValueError, match="--frames"):
        inspect_lib.inspect(inspect_lib.InspectConfig(run_dir=run_dir, frames=0))
    with pytest.raises(ValueError, match=r"\['scene', 'tool'\]"):
        inspect_lib.inspect(inspect_lib.InspectConfig(run_dir=run_dir, cameras=("wrist",)))


# -- disentangled (DisDP, DisBC) and DINOv2 runs, from random params ------------------------
# No training and no rollout: a run directory is written the way train.imitation writes one
# (config.json + an orbax checkpoint with normaliser stats) and loaded by lab.runs; the
# pictures are drawn from random frames.

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
# One conv layer per camera encoder: compile time dominates these tests.
SMALL = {"cnn_filters": (8,), "cnn_strides": (2,)}


def _random_state(policy, seed):
    """A TrainState of the right tree, N(0, 0.1^2) float leaves, without compiling ``init``."""
    from mjxrobust.agents.imitation import learner

    shapes = jax.eval_shape(lambda key: learner.init(policy, key), jax.random.key(0))
    rng = np.random.default_rng(seed)

    def fill(x):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            return jax.random.key(0)
        if jnp.issubdtype(x.dtype, jnp.floating):
            return jnp.asarray(0.1 * rng.standard_normal(x.shape), x.dtype)
        return jnp.zeros(x.shape, x.dtype)

    return jax.tree.map(fill, shapes)


def _write_run(run_dir, policy, obs_mode="hybrid"):
    """config.json and one checkpoint, as ``train.imitation`` writes them."""
    from lab import imitation
    from lab.configs.imitation import ExperimentConfig
    from mjxrobust.checkpoint import Checkpointer
    from mjxrobust.data import normalize as norm_lib

    cfg = ExperimentConfig(name=run_dir.name, run_dir=run_dir, obs_mode=obs_mode, policy=policy)
    imitation.prepare_run_dir(cfg)
    rng = np.random.default_rng(1)
    norms = {
        "action": norm_lib.fit_normalizer(rng.standard_normal((10, policy.action_dim))),
        "proprio": norm_lib.fit_normalizer(rng.standard_normal((10, policy.proprio_dim))),
    }
    ckpt = Checkpointer(run_dir / "checkpoints")
    ckpt.save(7, _random_state(policy, seed=0), {"normalizers": norm_lib.to_dict(norms)})
    ckpt.close()
    return run_dir


@pytest.fixture(scope="module")
def disentangled_run(tmp_path_factory):
    """A tiny DisDP run (2 cameras of 16 px, hybrid) with random params, loaded by lab.runs."""
    from mjxrobust.agents.imitation.config import tiny_config

    policy = tiny_config("beso", representation="disentangled", proprio_dim=2, **SMALL)
    run_dir = _write_run(tmp_path_factory.mktemp("disdp") / "tiny-disdp", policy)
    return runs.load_run(run_dir)


def _video(policy, k=1, t=4, seed=3):
    """Random frames [K, T, C, H, W, 3] uint8 standing in for a rollout."""
    size = policy.image_size
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (k, t, policy.num_cams, size, size, 3), dtype=np.uint8)


def test_disentangled_pictures_and_the_points_of_the_projection(
    disentangled_run, tmp_path, monkeypatch
):
    import imageio.v3 as iio

    run = disentangled_run
    assert run.policy.disentangled and run.step == 7
    video = _video(run.policy)  # K = 1 episode of T = 4 frames, C = 2 cameras
    projected, drawn = [], []

    def project_fn(x, seed):  # records its input; a fixed, recognisable projection
        projected.append(np.asarray(x))
        return np.asarray(x)[:, :2] * 2.0, "test projection"

    real_save = inspect_lib.save_embedding

    def save_embedding(path, points, camera, names, title, shared=None):
        drawn.append((path.name, points, camera, shared, title))
        return real_save(path, points, camera, names, title, shared=shared)

    monkeypatch.setattr(inspect_lib, "save_embedding", save_embedding)
    cfg = inspect_lib.InspectConfig(run_dir=run.run_dir, out=tmp_path / "pics", frames=2)
    written = inspect_lib.write_pictures(run, video, ["scene", "tool"], cfg, project_fn)
    names = {"saliency", "keypoints", "embedding", "saliency_shared_private",
             "embedding_shared_private"}  # fmt: skip
    assert set(written) == names
    images = {}
    for name, path in written.items():
        assert path == tmp_path / "pics" / f"{name}.png" and path.read_bytes()[:8] == PNG_MAGIC
        images[name] = iio.imread(path)
        assert images[name].ndim == 3 and images[name].std() > 0, name
    # 2 frames x {shared, private} rows over 2 camera columns: twice the rows of saliency.png.
    sp, plain = images["saliency_shared_private"], images["saliency"]
    assert sp.shape[1] == plain.shape[1] and sp.shape[0] > 1.6 * plain.shape[0]

    # The shared/private projection gets 2 C M = 2 * 2 * 4 points: every v, then every u,
    # frame-major, each equal to the policy's own encode_with_embeddings (To = 1).
    m, c, d = 4, 2, run.policy.representation.disent_dim
    x = projected[1]
    assert x.shape == (2 * c * m, d)
    obs = {"rgb": jnp.asarray(video[0][:, None]), "proprio": jnp.zeros((m, 1, 2))}
    _, (v, u) = PolicyNet(run.policy).apply(
        {"params": run.params}, obs, method=PolicyNet.encode_with_embeddings
    )
    for r in range(2 * c * m):
        kind, (frame, cam) = (v if r < c * m else u), divmod(r % (c * m), c)
        np.testing.assert_allclose(x[r], kind[frame, 0, cam], rtol=1e-5, atol=1e-6)
    name, points, camera, shared, title = drawn[1]
    assert name == "embedding_shared_private.png" and "test projection" in title
    np.testing.assert_array_equal(points, x[:, :2] * 2.0)
    np.testing.assert_array_equal(camera, [0, 1] * (2 * m))
    np.testing.assert_array_equal(shared, [True] * (c * m) + [False] * (c * m))
    # The per-camera features picture keeps its one point per frame and camera, unmarked.
    assert drawn[0][0] == "embedding.png" and len(drawn[0][1]) == c * m and drawn[0][3] is None


def test_shared_and_private_saliency_stay_on_their_own_camera(disentangled_run):
    policy, params = disentangled_run.policy, disentangled_run.params
    frames = _video(policy)[0, :2]  # [N=2, C, H, W, 3]
    fn = jax.jit(inspect_lib.embedding_saliency_maps, static_argnums=0)
    sal = np.asarray(fn(policy, params, jnp.asarray(frames)))
    size = policy.image_size
    assert sal.shape == (2, 2, 2, 2, size, size)  # [N, shared/private, embedding cam, image cam]
    # The shared head's weights are common, but v_c only sees camera c's features.
    assert np.all(sal[:, :, 0, 1] == 0) and np.all(sal[:, :, 1, 0] == 0)
    assert np.all(sal[:, :, 0, 0].max(axis=(-2, -1)) > 0)
    assert np.all(sal[:, :, 1, 1].max(axis=(-2, -1)) > 0)
    # Shared and private look differently at the same image.
    assert not np.allclose(sal[:, 0, 1, 1], sal[:, 1, 1, 1])

    # Oracle: ||v_1|| of frame 0 from the policy's encode_with_embeddings, differentiated
    # w.r.t. the float images of both cameras.
    def norm_v1(images):  # [1, C, H, W, 3] in [0, 1]
        obs = {"rgb": images[:, None], "proprio": jnp.zeros((1, 1, policy.proprio_dim))}
        _, (v, _) = PolicyNet(policy).apply(
            {"params": params}, obs, method=PolicyNet.encode_with_embeddings
        )
        return jnp.linalg.norm(v[0, 0, 1])

    grad = jax.jit(jax.grad(norm_v1))(jnp.asarray(frames[:1], jnp.float32) / 255.0)[0]
    assert np.all(np.asarray(grad[0]) == 0)
    np.testing.assert_allclose(np.abs(grad[1]).max(axis=-1), sal[0, 0, 1, 1], rtol=1e-4, atol=1e-7)


def test_shared_private_points_and_labels_by_hand():
    # M = 2 frames, C = 3 cameras, D = 1: v[m, c] = 10 m + c, u = -v.
    v = (10 * np.arange(2)[:, None] + np.arange(3))[..., None].astype(float)
    x, camera, shared = inspect_lib.shared_private_points(v, -v)
    np.testing.assert_array_equal(x[:, 0], [0, 1, 2, 10, 11, 12, 0, -1, -2, -10, -11, -12])
    np.testing.assert_array_equal(camera, [0, 1, 2] * 4)
    np.testing.assert_array_equal(shared, [True] * 6 + [False] * 6)


def test_projection_prefers_umap_then_tsne_then_pca(monkeypatch):
    import sys
    import types

    calls = []

    class FakeUMAP:
        def __init__(self, **kwargs):
            calls.append(kwargs)

        def fit_transform(self, x):
            return np.zeros((len(x), 2))

    x = np.random.default_rng(0).standard_normal((10, 4))
    monkeypatch.setitem(sys.modules, "umap", types.SimpleNamespace(UMAP=FakeUMAP))
    points, method = plots.project_2d(x, seed=5, umap_first=True)
    assert method == "UMAP" and points.shape == (10, 2)
    assert calls == [{"n_components": 2, "n_neighbors": 9, "random_state": 5}]
    # Plain runs keep t-SNE / PCA; without umap-learn and scikit-learn, PCA says why.
    monkeypatch.setitem(sys.modules, "sklearn", None)
    monkeypatch.setitem(sys.modules, "sklearn.manifold", None)
    assert plots.project_2d(x, seed=5)[1] == "PCA (scikit-learn not installed, so no t-SNE)"
    monkeypatch.setitem(sys.modules, "umap", None)
    points, method = plots.project_2d(x, seed=5, umap_first=True)
    assert method.startswith("PCA (neither umap-learn nor scikit-learn")
    np.testing.assert_allclose(points, plots.pca_2d(x))
    assert len(calls) == 1 and plots.project_2d(x[:4], 0, True)[1].startswith("PCA (too few")


# -- DINOv2: keypoints over the patch grid -------------------------------------------------


def test_grid_to_pixels_by_hand():
    # 28 px on a 2x2 patch grid (stride 14): x = -1 is patch 0, centred at pixel
    # (0 + 1/2) 14 - 1/2 = 6.5; x = 1 is patch 1 at 20.5; x = 0 halfway, 13.5.
    pts = jnp.asarray([[-1.0, -1.0], [1.0, 1.0], [0.0, 1.0]])
    np.testing.assert_allclose(
        inspect_lib.grid_to_pixels(pts, (2, 2), (28, 28)), [[6.5, 6.5], [20.5, 20.5], [13.5, 20.5]]
    )
    # 32 px resized to 28 (2 patches): patch 0 spans resized pixels [0, 14), centre 7 in edge
    # coordinates, 7 * 32 / 28 = 8 in the original's, pixel 7.5; patch 1: 21 -> 24 -> 23.5.
    np.testing.assert_allclose(inspect_lib.grid_to_pixels(pts[:2], (2, 2), (32, 32)),
                               [[7.5, 7.5], [23.5, 23.5]])  # fmt: skip
    # Non-square: (x, y) = (-1, 1) on a 1x3 grid (h = 1, w = 3) of a 20 x 42 image: column
    # 0.5 * 14 - 0.5 = 6.5; the singleton row axis puts y (0 from the soft-argmax) at 9.5.
    np.testing.assert_allclose(
        inspect_lib.grid_to_pixels(jnp.asarray([[-1.0, 0.0]]), (1, 3), (20, 42)), [[6.5, 9.5]]
    )


@pytest.fixture(scope="module")
def dino():
    from mjxrobust.agents.imitation.config import tiny_config

    policy = tiny_config("beso", encoder="dinov2", encoder_pool="projection", vit_dim=64,
                         vit_depth=1, vit_heads=2, dinov2_pretrained=False, image_size=28)  # fmt: skip
    return policy, _random_state(policy, seed=2).ema_params


def test_dinov2_keypoints_are_patch_centres_in_image_pixels(dino):
    policy, params = dino
    assert inspect_lib.patch_grid(policy, (28, 28)) == (2, 2)
    assert inspect_lib.patch_grid(policy, (32, 32)) == (2, 2)  # 32 -> 28
    assert inspect_lib.patch_grid(policy.replace(vit_image_size=42), (28, 28)) == (
        3,
        3,
    )
    frames = _frames(policy, n=2, seed=4)  # [2, C, 28, 28, 3]
    fn = jax.jit(inspect_lib.keypoints, static_argnums=0)
    kps = np.asarray(fn(policy, params, jnp.asarray(frames)))
    assert kps.shape == (2, 2, policy.encoder.vit_dim, 2)  # one keypoint per token channel
    # The head's own soft-argmax, [-1, 1] over the 2x2 patch grid, mapped by hand:
    # pixel = 6.5 + (x + 1) / 2 * 14 (patch centres 6.5 and 20.5).
    for c in range(2):
        encoder = projection.FrozenDinoEncoder(
            vit=vit.ViTConfig(embed_dim=64, depth=1, num_heads=2),
            head=projection.HeadConfig(out_dim=policy.encoder.feature_dim),
        )
        cam = {"params": params["obs_encoder"][f"cam{c}"]}
        apply = jax.jit(functools.partial(encoder.apply, method="keypoints"))
        norm = np.asarray(apply(cam, jnp.asarray(frames[:, c])))
        np.testing.assert_allclose(kps[:, c], 6.5 + (norm + 1) / 2 * 14, rtol=1e-5, atol=1e-4)
    # Soft-argmax averages patch centres: inside [6.5, 20.5], not the image's [-0.5, 27.5].
    assert np.all(kps >= 6.5 - 1e-4) and np.all(kps <= 20.5 + 1e-4) and kps.std() > 0


def test_dinov2_saliency_passes_the_frozen_backbone(dino):
    policy, params = dino
    frames = jnp.asarray(_frames(policy, n=1, seed=5))

    @jax.jit
    def features_and_frozen_grad(params, rgb):
        x = rgb.astype(jnp.float32) / 255.0
        features = functools.partial(inspect_lib.camera_features, policy, params)
        with inspect_lib.gradient_through_frozen_backbones():
            through = features(x)
        return features(x), through, jax.grad(lambda x: features(x).sum())(x)

    plain, through, frozen = features_and_frozen_grad(params, frames)
    # The same forward values; training's stop_gradient gives zero pixel gradients ...
    np.testing.assert_array_equal(np.asarray(through), np.asarray(plain))
    assert np.all(np.asarray(frozen) == 0)
    # ... while the saliency's pass the backbone, each camera's staying on its own image.
    sal = np.asarray(jax.jit(inspect_lib.saliency_maps, static_argnums=0)(policy, params, frames))
    assert np.all(sal[:, 0, 1] == 0) and np.all(sal[:, 1, 0] == 0)
    assert np.all(sal[:, 0, 0].max(axis=(-2, -1)) > 0) and np.all(
        sal[:, 1, 1].max(axis=(-2, -1)) > 0
    )
