"""A Diffusion Policy on the frozen DINOv2 encoder (DINOv2-DP Sec. II-C): only the head learns.

A tiny ViT (width 64, one block) stands in for ViT-S/14; the pretrained path is
exercised with weights written to a safetensors file in the official key layout.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from safetensors.numpy import save_file

from mjxrobust.agents import imitation as im
from mjxrobust.agents.imitation import networks
from mjxrobust.nets import dinov2_weights, projection, vit

FAST = {"xla_backend_optimization_level": 0}


def _config(**overrides) -> im.PolicyConfig:
    base = dict(
        encoder="dinov2",
        encoder_pool="projection",
        vit_dim=64,
        vit_depth=1,
        vit_heads=2,
        image_size=28,
        feature_dim=16,
        dinov2_pretrained=False,
        weight_decay=0.1,  # large, so decay reaching the backbone would show
    )
    base.update(overrides)
    return im.tiny_config("dp_unet", **base)


def _batch(config: im.PolicyConfig, key: jax.Array, batch: int = 2) -> dict:
    k1, k2, k3 = jax.random.split(key, 3)
    to, c, s = config.obs_horizon, config.num_cams, config.image_size
    rgb = jax.random.randint(k1, (batch, to, c, s, s, 3), 0, 256, jnp.int32).astype(jnp.uint8)
    proprio = jax.random.normal(k2, (batch, to, config.proprio_dim))
    action = jax.random.uniform(k3, (batch, config.pred_horizon, 2), minval=-1, maxval=1)
    return {"obs": {"rgb": rgb, "proprio": proprio}, "action": action}


def _split(params) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(frozen backbone leaves, trainable leaves)."""
    mask = projection.trainable_mask(params)
    frozen, train = [], []
    for leaf, m in zip(jax.tree.leaves(params), jax.tree.leaves(mask), strict=True):
        (train if m else frozen).append(np.asarray(leaf))
    return frozen, train


@pytest.fixture(scope="module")
def updated():
    config = _config()
    state0 = jax.jit(im.init, static_argnums=0, compiler_options=FAST)(config, jax.random.key(0))
    update = jax.jit(im.update, static_argnums=0, compiler_options=FAST)
    state = state0
    for i in range(2):
        state, metrics = update(config, state, _batch(config, jax.random.key(i + 1)))
    return config, state0, state, metrics


def test_only_the_projection_head_and_policy_learn(updated):
    config, state0, state, metrics = updated
    assert np.isfinite(float(metrics["train/loss"]))
    frozen0, train0 = _split(state0.params)
    frozen1, train1 = _split(state.params)
    # One backbone per camera, each a full ViT's parameter set.
    vit_leaves = len(jax.tree.leaves(state0.params["obs_encoder"]["cam0"]["frozen_vit"]))
    assert len(frozen0) == config.num_cams * vit_leaves
    for a, b in zip(frozen0, frozen1, strict=True):
        np.testing.assert_array_equal(a, b)  # no gradient step and no weight decay
    changed = [not np.array_equal(a, b) for a, b in zip(train0, train1, strict=True)]
    assert np.mean(changed) > 0.9
    head = jax.tree.leaves(state.params["obs_encoder"]["cam0"]["head"])
    head0 = jax.tree.leaves(state0.params["obs_encoder"]["cam0"]["head"])
    assert any(not np.array_equal(a, b) for a, b in zip(head0, head, strict=True))


def test_param_counts_split_backbone_from_head(updated):
    config, state0, _, _ = updated
    total, learnable = im.param_counts(state0.params)
    one_vit = sum(
        x.size for x in jax.tree.leaves(state0.params["obs_encoder"]["cam0"]["frozen_vit"])
    )
    # Independent count of one tiny ViT from its definition: patch conv, cls, pos, mask
    # token, per block 2 norms + qkv + proj + 2 LayerScales + MLP, final norm.
    d, p, grid = 64, 14, 37
    block = (
        2 * 2 * d
        + (3 * d * d + 3 * d)
        + (d * d + d)
        + 2 * d
        + (4 * d * d + 4 * d)
        + (4 * d * d + d)
    )
    expected_vit = (3 * p * p * d + d) + d + (1 + grid * grid) * d + d + block + 2 * d
    assert one_vit == expected_vit
    assert total - learnable == config.num_cams * one_vit


def test_pretrained_backbone_is_loaded_into_every_camera(tmp_path):
    config = _config()
    vit_cfg = networks.vit_config(config)
    module = vit.DinoViT(vit_cfg)
    weights = module.init(jax.random.key(7), jnp.zeros((1, 28, 28, 3)))["params"]
    path = tmp_path / "tiny_dinov2.safetensors"
    save_file(dinov2_weights.params_to_state_dict(weights), str(path))
    pretrained = _config(dinov2_pretrained=True, dinov2_weights=str(path))
    params = jax.jit(im.init, static_argnums=0, compiler_options=FAST)(
        pretrained, jax.random.key(0)
    ).params
    for cam in ("cam0", "cam1"):
        got = jax.tree.leaves(params["obs_encoder"][cam]["frozen_vit"])
        for a, b in zip(jax.tree.leaves(weights), got, strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_missing_weights_name_the_file(tmp_path):
    missing = tmp_path / "nowhere" / "dinov2_vits14.safetensors"
    config = _config(dinov2_pretrained=True, dinov2_weights=str(missing))
    with pytest.raises(FileNotFoundError, match="nowhere"):
        im.init(config, jax.random.key(0))


@pytest.mark.parametrize(
    "overrides, message",
    [
        (dict(vit_dim=96, vit_heads=2), "vit_dim must be a multiple of 64"),
        (dict(vit_image_size=30), "vit_image_size"),
        (dict(encoder_pool="avg"), "encoder.pool for 'dinov2'"),
        (dict(vit_heads=3), "vit_heads=3 must divide"),
    ],
)
def test_config_errors(overrides, message):
    with pytest.raises(ValueError, match=message):
        _config(**overrides)


def test_table_one_counts_of_the_paper_sized_presets():
    """Shapes only. ResNet-18's trunk (no FC) has 11,176,512 parameters; the spatial-softmax
    head adds a 1x1 conv to 32 keypoints and a Dense to F = 64. ViT-S/14 has 22,056,576."""
    from eval.bench import preset_param_counts

    resnet = preset_param_counts("pusht-dp-resnet-image")
    assert resnet["encoder_total_per_camera"] == 11_176_512 + (512 * 32 + 32) + (64 * 64 + 64)
    assert resnet["total"] == resnet["learnable"]
    dino = preset_param_counts("pusht-dp-dinov2-image")
    frozen = dino["encoder_total_per_camera"] - dino["encoder_learnable_per_camera"]
    assert frozen == 22_056_576
    assert dino["total"] - dino["learnable"] == 2 * frozen
    with pytest.raises(ValueError, match="unknown preset"):
        preset_param_counts("pusht-nope")
