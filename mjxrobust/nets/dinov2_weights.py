"""Pretrained DINOv2 ViT-S/14 weights: official state dict <-> flax params of ``DinoViT``.

The weights live in one safetensors file that keeps the official PyTorch key
names and layouts (``patch_embed.proj.weight``, ``blocks.0.attn.qkv.weight``,
``blocks.0.ls1.gamma``, ``pos_embed``, ``cls_token``, ``mask_token``,
``norm.weight``, ...; timm's ``vit_small_patch14_dinov2`` uses the same names
and only drops ``mask_token``). Nothing is fetched at run time and nothing is
unpickled except by the one-off converter, through
``torch.load(..., weights_only=True)``::

    # once, on a machine with torch, after downloading the official release
    python -m mjxrobust.nets.dinov2_weights convert dinov2_vits14_pretrain.pth \\
        ~/.cache/mjxrobust/dinov2_vits14.safetensors

    params = load_dinov2_params()  # from $MJXROBUST_DINOV2 or the path above
    out = DinoViT(vit_s14()).apply({"params": params}, images)
"""

import argparse
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjxrobust.nets.vit import DinoViT, ViTConfig, vit_s14

ENV_VAR = "MJXROBUST_DINOV2"
DEFAULT_PATH = Path("~/.cache/mjxrobust/dinov2_vits14.safetensors")
OFFICIAL_URL = "https://dl.fbaipublicfiles.com/dinov2/dinov2_vits14/dinov2_vits14_pretrain.pth"

# Keys a checkpoint may lack: timm drops the (forward-unused) iBOT mask token.
_OPTIONAL_KEYS = ("mask_token",)

Params = dict[str, Any]


__all__ = [
    "DEFAULT_PATH",
    "ENV_VAR",
    "OFFICIAL_URL",
    "convert_checkpoint",
    "convert_state_dict",
    "default_weights_path",
    "expected_state_dict_shapes",
    "load_dinov2_params",
    "params_to_state_dict",
    "read_torch_state_dict",
]


def default_weights_path() -> Path:
    """Where the converted weights are looked for: ``$MJXROBUST_DINOV2`` or ``DEFAULT_PATH``."""
    return Path(os.environ.get(ENV_VAR) or DEFAULT_PATH).expanduser()


def _torch_key(path: tuple[str, ...]) -> str:
    """Official state-dict key of one flax parameter path (``blocks_3/attn/qkv/kernel``)."""
    parts = []
    for i, name in enumerate(path):
        if name.startswith("blocks_"):
            name = "blocks." + name.removeprefix("blocks_")
        elif name == "patch_embed":
            name = "patch_embed.proj"
        elif name in ("kernel", "scale") and i == len(path) - 1:
            name = "weight"  # Linear/Conv weight and LayerNorm weight alike
        parts.append(name)
    return ".".join(parts)


def _to_flax_layout(path: tuple[str, ...], array: np.ndarray) -> np.ndarray:
    """Torch layout -> flax: Linear [out, in] -> [in, out]; Conv OIHW -> HWIO."""
    if path[-1] != "kernel":
        return array
    return array.transpose(2, 3, 1, 0) if array.ndim == 4 else array.T


def _to_torch_layout(path: tuple[str, ...], array: np.ndarray) -> np.ndarray:
    """Inverse of ``_to_flax_layout``."""
    if path[-1] != "kernel":
        return array
    return array.transpose(3, 2, 0, 1) if array.ndim == 4 else array.T


def _flax_param_shapes(config: ViTConfig) -> dict[tuple[str, ...], tuple[int, ...]]:
    """Shapes of ``DinoViT(config)``'s params by path, traced without allocating."""
    p = config.patch_size
    shapes = jax.eval_shape(DinoViT(config).init, jax.random.key(0), jnp.zeros((1, p, p, 3)))
    flat = jax.tree_util.tree_flatten_with_path(shapes["params"])[0]
    return {tuple(k.key for k in path): tuple(leaf.shape) for path, leaf in flat}


def expected_state_dict_shapes(config: ViTConfig) -> dict[str, tuple[int, ...]]:
    """Official key -> tensor shape (torch layout) of a DINOv2 ViT with these sizes.

    Args:
      config: the ViT sizes.

    Returns:
      e.g. ``{"patch_embed.proj.weight": (384, 3, 14, 14), ...}`` for ViT-S/14.
    """
    out = {}
    for path, shape in _flax_param_shapes(config).items():
        out[_torch_key(path)] = _to_torch_layout(path, np.empty(shape, np.bool_)).shape
    return out


def _check_keys(state_dict: Mapping[str, Any], expected: Mapping[str, Any]) -> None:
    """Raises ValueError naming unexpected or missing keys."""
    unexpected = sorted(set(state_dict) - set(expected))
    missing = sorted(set(expected) - set(state_dict) - set(_OPTIONAL_KEYS))
    if not unexpected and not missing:
        return
    hint = ""
    if any(k.startswith(("embeddings.", "encoder.layer")) for k in unexpected):
        hint = (
            " (these are HF transformers names; use the official dinov2_vits14_pretrain.pth "
            "or timm's vit_small_patch14_dinov2 weights)"
        )
    elif any("register_tokens" in k for k in unexpected):
        hint = " (a register-token DINOv2 variant; this loader is for the plain ViT-S/14)"
    raise ValueError(
        f"DINOv2 state dict does not match the ViT config: unexpected keys {unexpected[:8]}"
        f"{' ...' if len(unexpected) > 8 else ''}, missing keys {missing[:8]}"
        f"{' ...' if len(missing) > 8 else ''}{hint}"
    )


def convert_state_dict(
    state_dict: Mapping[str, np.ndarray], config: ViTConfig | None = None
) -> Params:
    """Official DINOv2 state dict (torch names and layouts) -> ``DinoViT`` params.

    Every tensor is shape-checked against ``config`` before conversion; a
    missing ``mask_token`` (timm checkpoints) is filled with zeros, since the
    forward pass never reads it.

    Args:
      state_dict: key -> array, e.g. from ``safetensors.numpy.load_file``.
      config: the ViT sizes; default ``vit_s14()``.

    Returns:
      The flax ``params`` collection (a nested dict of float32 ``jax.Array``),
      for ``DinoViT(config).apply({"params": params}, images)``.

    Raises:
      ValueError: naming any unexpected, missing or wrongly shaped key.
    """
    config = config or vit_s14()
    flax_shapes = _flax_param_shapes(config)
    expected = {_torch_key(path): path for path in flax_shapes}
    _check_keys(state_dict, expected)
    params: Params = {}
    for key, path in expected.items():
        want = _to_torch_layout(path, np.empty(flax_shapes[path], np.bool_)).shape
        if key not in state_dict:  # an optional key, see _OPTIONAL_KEYS
            array = np.zeros(want, np.float32)
        else:
            array = np.asarray(state_dict[key])
        if tuple(array.shape) != want:
            raise ValueError(
                f"DINOv2 weight {key!r} has shape {tuple(array.shape)}, expected {want} "
                f"for {config}"
            )
        node = params
        for name in path[:-1]:
            node = node.setdefault(name, {})
        node[path[-1]] = jnp.asarray(_to_flax_layout(path, array.astype(np.float32)))
    return params


def params_to_state_dict(params: Params) -> dict[str, np.ndarray]:
    """``DinoViT`` params -> official state dict (inverse of ``convert_state_dict``).

    Args:
      params: the flax ``params`` collection of a ``DinoViT``.

    Returns:
      Official key -> float32 numpy array in torch layout.
    """
    flat = jax.tree_util.tree_flatten_with_path(params)[0]
    out = {}
    for path, leaf in flat:
        names = tuple(k.key for k in path)
        out[_torch_key(names)] = np.ascontiguousarray(
            _to_torch_layout(names, np.asarray(leaf, np.float32))
        )
    return out


def _missing_weights_error(path: Path) -> FileNotFoundError:
    """The error for absent weights, saying how to obtain them."""
    return FileNotFoundError(
        f"DINOv2 ViT-S/14 weights not found at {path}. Download dinov2_vits14_pretrain.pth "
        f"from the official DINOv2 release ({OFFICIAL_URL}; see "
        "github.com/facebookresearch/dinov2), then convert it once (needs torch): "
        f"`python -m mjxrobust.nets.dinov2_weights convert dinov2_vits14_pretrain.pth {path}`. "
        f"To use a file elsewhere, set {ENV_VAR}=/path/to/dinov2_vits14.safetensors."
    )


def load_dinov2_params(path: str | Path | None = None, config: ViTConfig | None = None) -> Params:
    """Loads converted DINOv2 weights (safetensors, official key names) as flax params.

    Args:
      path: the safetensors file; default ``default_weights_path()``.
      config: the ViT sizes; default ``vit_s14()``.

    Returns:
      ``DinoViT(config)`` params, see ``convert_state_dict``.

    Raises:
      FileNotFoundError: the file is absent (the message says how to get it).
      ValueError: the file is not safetensors, or a key or shape does not match.
    """
    from safetensors.numpy import load_file

    path = Path(path).expanduser() if path is not None else default_weights_path()
    if not path.is_file():
        raise _missing_weights_error(path)
    if path.suffix in (".pth", ".pt", ".bin"):
        raise ValueError(
            f"{path} is a PyTorch pickle; convert it first: "
            f"`python -m mjxrobust.nets.dinov2_weights convert {path} OUT.safetensors`"
        )
    return convert_state_dict(load_file(str(path)), config)


def read_torch_state_dict(path: str | Path) -> dict[str, np.ndarray]:
    """Reads a PyTorch state dict (``.pth``) with ``torch.load(weights_only=True)``.

    Args:
      path: the checkpoint, e.g. the official ``dinov2_vits14_pretrain.pth``.

    Returns:
      key -> float32 numpy array.

    Raises:
      ImportError: torch is not installed (only this conversion step needs it).
      ValueError: the file does not hold a flat ``{name: tensor}`` state dict.
    """
    try:
        import torch
    except ImportError as err:
        raise ImportError(
            "converting a PyTorch checkpoint (.pth) needs torch, which is not installed: "
            "`pip install torch` (the CPU build is enough). Loading the converted "
            ".safetensors file does not need torch."
        ) from err
    # weights_only: never run pickled code from a file a user hands us.
    obj = torch.load(str(path), map_location="cpu", weights_only=True)
    if not isinstance(obj, Mapping) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise ValueError(f"{path} does not hold a flat {{name: tensor}} state dict")
    return {k: v.detach().to(torch.float32).cpu().numpy() for k, v in obj.items()}


def convert_checkpoint(src: str | Path, dst: str | Path, config: ViTConfig | None = None) -> Path:
    """Converts a ``.pth`` (or re-checks a ``.safetensors``) DINOv2 checkpoint to safetensors.

    The output keeps the official key names and layouts (float32); it is
    validated with ``convert_state_dict`` first and written atomically.

    Args:
      src: the official ``dinov2_vits14_pretrain.pth`` (or a safetensors file).
      dst: the output ``.safetensors`` path (parent directories are created).
      config: the ViT sizes; default ``vit_s14()``.

    Returns:
      The resolved output path.
    """
    from safetensors.numpy import load_file, save_file

    src, dst = Path(src).expanduser(), Path(dst).expanduser()
    if not src.is_file():
        raise FileNotFoundError(f"checkpoint {src} not found (download it from {OFFICIAL_URL})")
    state = load_file(str(src)) if src.suffix == ".safetensors" else read_torch_state_dict(src)
    convert_state_dict(state, config)  # fail before writing anything
    state = {k: np.ascontiguousarray(v, np.float32) for k, v in state.items()}
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(dst.name + ".tmp")
    save_file(state, str(tmp), metadata={"format": "dinov2 state dict, official key names"})
    os.replace(tmp, dst)
    return dst


def main(argv: Sequence[str] | None = None) -> int:
    """CLI: ``python -m mjxrobust.nets.dinov2_weights convert IN.pth [OUT.safetensors]``.

    Returns:
      The exit status: 0 on success, 1 on a missing file, missing torch or a
      checkpoint that is not DINOv2 ViT-S/14 (the reason goes to stderr).
    """
    parser = argparse.ArgumentParser(prog="python -m mjxrobust.nets.dinov2_weights")
    sub = parser.add_subparsers(dest="command", required=True)
    conv = sub.add_parser("convert", help="official .pth -> safetensors (needs torch)")
    conv.add_argument("src", type=Path, help="e.g. dinov2_vits14_pretrain.pth")
    conv.add_argument(
        "dst", type=Path, nargs="?", default=None, help=f"default: ${ENV_VAR} or {DEFAULT_PATH}"
    )
    args = parser.parse_args(argv)
    try:
        dst = convert_checkpoint(args.src, args.dst or default_weights_path())
    except (FileNotFoundError, ImportError, ValueError) as err:
        # Input problems get a one-line message, not a traceback.
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(f"wrote {dst}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
