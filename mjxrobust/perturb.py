"""Perturbations as data: camera reliability masks and visual variation factors.

Reliability masks (DisDP, Eq. 2). Every camera c has a reliability M_c in
[0, 1]: 1 is a reliable camera, 0 an unavailable one, values in between a
noisy one whose noise grows as M_c falls. On uint8 images I (pixel values
0..255) the perturbed image is

    I'_c = 0                                                     if M_c = 0,
    I'_c = round(clip(I_c + 255 * sigma(M_c) * eps, 0, 255))     otherwise,
    sigma(M_c) = noise_scale * (1 - M_c),   eps ~ N(0, 1) per pixel and channel,

so M_c = 1 leaves the image bit-for-bit unchanged (sigma = 0), M_c = 0 replaces
it by zeros (a dropped camera, as the zero image the Hadamard product of Eq. 2
gives), and the noise std sigma is linear in 1 - M_c with
``noise_scale`` (default 0.5, i.e. std 127.5 grey levels just above M = 0) as
its slope. Fresh noise is drawn for every observation.

Variation factors. Each factor is a frozen dataclass whose pure
``sample(key, base) -> RenderVariation`` draws one episode's look from the
distribution stated in its docstring, starting from the env's nominal
``base`` variation. A factor only names geoms and cameras by id: which geoms
are the task's "object", "table" or "background" comes from the env (or a
per-task mapping in the suite definitions), never from this library. The
factors follow The Colosseum's (Pumacay et al., 2024) variation factors
(object colour, table colour, table texture, background texture, light colour,
camera pose, distractors, with its ranges) and the fixed colour and camera
offsets of the DINOv2 Diffusion Policy OOD tests (``FixedColour``,
``CameraOffset`` with ``parent_offset_to_camera`` / ``mount_rotation_to_camera``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from mjxrobust.render import RenderVariation

DEFAULT_NOISE_SCALE = 0.5
# The Colosseum's colour library (colosseum/variations/const.py), name -> rgb.
COLOSSEUM_COLOURS: dict[str, tuple[float, float, float]] = {
    "red": (1.0, 0.0, 0.0),
    "maroon": (0.5, 0.0, 0.0),
    "lime": (0.0, 1.0, 0.0),
    "green": (0.0, 0.5, 0.0),
    "blue": (0.0, 0.0, 1.0),
    "navy": (0.0, 0.0, 0.5),
    "yellow": (1.0, 1.0, 0.0),
    "cyan": (0.0, 1.0, 1.0),
    "magenta": (1.0, 0.0, 1.0),
    "silver": (0.75, 0.75, 0.75),
    "gray": (0.5, 0.5, 0.5),
    "orange": (1.0, 0.5, 0.0),
    "olive": (0.5, 0.5, 0.0),
    "purple": (0.5, 0.0, 0.5),
    "teal": (0.0, 0.5, 0.5),
    "azure": (0.0, 0.5, 1.0),
    "violet": (0.5, 0.0, 1.0),
    "rose": (1.0, 0.0, 0.5),
    "black": (0.0, 0.0, 0.0),
    "white": (1.0, 1.0, 1.0),
}
PALETTE = tuple(COLOSSEUM_COLOURS.values())
# Second texture colour of a recoloured geom, as a fraction of its base colour
# (the convention of `render.default_variation`), so a textured geom stays textured.
_RGB2_FRACTION = 0.6
_TEXTURES = (1, 2, 3)  # checker, stripes, noise (see render.texture_weight)

# -- reliability masks -----------------------------------------------------------------


def noise_std(mask: jax.Array, noise_scale: float | jax.Array = DEFAULT_NOISE_SCALE) -> jax.Array:
    """Pixel noise std sigma(M) = noise_scale * (1 - M), in units of the full range 255.

    Args:
      mask: [C] reliabilities M in [0, 1] (clipped).
      noise_scale: the std just above M = 0.

    Returns:
      [C] float32 std per camera; 0 at M = 1. (At M = 0 the image is dropped instead.)
    """
    m = jnp.clip(jnp.asarray(mask, jnp.float32), 0.0, 1.0)
    return jnp.asarray(noise_scale, jnp.float32) * (1.0 - m)


def apply_reliability(
    rgb: jax.Array,
    mask: jax.Array,
    key: jax.Array,
    noise_scale: float | jax.Array = DEFAULT_NOISE_SCALE,
) -> jax.Array:
    """Applies per-camera reliability masks to one set of camera images (module docstring).

    Args:
      rgb: [C, H, W, 3] uint8 images.
      mask: [C] reliabilities M in [0, 1]: 1 unchanged, 0 zeroed, in between noisy.
      key: PRNG key of the pixel noise.
      noise_scale: slope of the noise std in 1 - M (std at M -> 0+, full range = 1).

    Returns:
      [C, H, W, 3] uint8 perturbed images.

    Raises:
      ValueError: if ``rgb`` is not [C, H, W, 3] uint8 or ``mask`` is not [C].
    """
    rgb, mask = jnp.asarray(rgb), jnp.asarray(mask, jnp.float32)
    if rgb.ndim != 4 or rgb.shape[-1] != 3 or rgb.dtype != jnp.uint8:
        raise ValueError(f"rgb must be [C, H, W, 3] uint8, got {rgb.shape} {rgb.dtype}")
    if mask.shape != rgb.shape[:1]:
        raise ValueError(f"mask must be [C={rgb.shape[0]}] (one M per camera), got {mask.shape}")
    sigma = 255.0 * noise_std(mask, noise_scale)[:, None, None, None]
    eps = jax.random.normal(key, rgb.shape, jnp.float32)
    noisy = jnp.round(jnp.clip(rgb.astype(jnp.float32) + sigma * eps, 0.0, 255.0))
    dropped = (mask <= 0.0)[:, None, None, None]
    return jnp.where(dropped, 0.0, noisy).astype(jnp.uint8)


@struct.dataclass
class CameraFaults:
    """One episode's camera reliabilities, carried in ``state.info`` by a wrapper.

    Attributes:
      mask: [C] float32 reliabilities M.
      noise_scale: [] float32 slope of the noise std (``noise_std``).
      key: [] typed PRNG key of the episode's pixel noise.
      step: [] int32 observations made so far (noise key of observation t is
        ``fold_in(key, t)``).
    """

    mask: jax.Array  # [C] float32
    noise_scale: jax.Array  # [] float32
    key: jax.Array  # [] typed key
    step: jax.Array  # [] int32


def perturb_observation(obs: dict[str, Any], faults: CameraFaults) -> dict[str, Any]:
    """The observation as a policy with these camera faults sees it (only ``rgb`` changes).

    Args:
      obs: observation dict with ``rgb`` [C, H, W, 3] uint8 (other entries pass through).
      faults: the episode's masks; observation ``faults.step`` draws its own noise.

    Returns:
      A new dict with ``rgb`` masked and noised.
    """
    if "rgb" not in obs:
        raise ValueError(f"camera faults need an 'rgb' observation; got keys {sorted(obs)}")
    key = jax.random.fold_in(faults.key, faults.step)
    rgb = apply_reliability(obs["rgb"], faults.mask, key, faults.noise_scale)
    return dict(obs, rgb=rgb)


# -- variation factors -----------------------------------------------------------------


class Factor(Protocol):
    """A variation factor: ``sample(key, base) -> variation``, pure and jit-able.

    A factor whose draw depends on where the episode's objects start (``Distractors``
    keeps clear of them) sets ``uses_scene = True`` and also offers
    ``sample_in(key, base, geom_xpos)``, given the reset state's geom centres [G, 3];
    ``Compose.sample`` hands them on when the caller has them.
    """

    def sample(self, key: jax.Array, base: RenderVariation) -> RenderVariation: ...


def _ids(geom_ids: Sequence[int], what: str) -> np.ndarray:
    ids = np.asarray(geom_ids, dtype=np.int32).reshape(-1)
    if ids.size == 0:
        raise ValueError(f"{what} needs at least one geom id")
    return ids


def _rgb3(value: Sequence[float], what: str) -> np.ndarray:
    arr = np.asarray(value, np.float32)
    if arr.shape != (3,):
        raise ValueError(f"{what} must be 3 values (r, g, b), got {value!r}")
    return arr


def _set_colour(base: RenderVariation, ids: np.ndarray, rgb: jax.Array) -> RenderVariation:
    """Sets the base colour [N, 3] (or [3]) of geoms ``ids``; rgb2 follows as 0.6 * rgb."""
    rgb = jnp.broadcast_to(jnp.asarray(rgb, jnp.float32), (ids.size, 3))
    return base.replace(
        geom_rgb=base.geom_rgb.at[ids].set(rgb),
        geom_rgb2=base.geom_rgb2.at[ids].set(_RGB2_FRACTION * rgb),
    )


@dataclasses.dataclass(frozen=True)
class Nominal:
    """No variation: the env's own look (a point mass at ``base``)."""

    def sample(self, key: jax.Array, base: RenderVariation) -> RenderVariation:
        del key
        return base


@dataclasses.dataclass(frozen=True)
class FixedColour:
    """Geoms painted one fixed colour: rgb = ``rgb`` (a point mass; DINOv2-DP colour tests).

    Attributes:
      geom_ids: geoms to paint.
      rgb: their colour in [0, 1]^3.
    """

    geom_ids: tuple[int, ...]
    rgb: tuple[float, float, float]

    def sample(self, key: jax.Array, base: RenderVariation) -> RenderVariation:
        del key
        ids = _ids(self.geom_ids, "FixedColour")
        return _set_colour(base, ids, jnp.asarray(_rgb3(self.rgb, "FixedColour.rgb")))


@dataclasses.dataclass(frozen=True)
class UniformColour:
    """Geoms recoloured uniformly: rgb ~ U(low, high) per channel (Colosseum table colour).

    Attributes:
      geom_ids: geoms to recolour.
      low: lower bound per channel (Colosseum's table colour: 0.25).
      high: upper bound per channel (Colosseum: 1.0).
      same: one draw for all geoms (one object) rather than one per geom.
    """

    geom_ids: tuple[int, ...]
    low: tuple[float, float, float] = (0.25, 0.25, 0.25)
    high: tuple[float, float, float] = (1.0, 1.0, 1.0)
    same: bool = True

    def sample(self, key: jax.Array, base: RenderVariation) -> RenderVariation:
        ids = _ids(self.geom_ids, "UniformColour")
        lo, hi = _rgb3(self.low, "UniformColour.low"), _rgb3(self.high, "UniformColour.high")
        n = 1 if self.same else ids.size
        rgb = jax.random.uniform(key, (n, 3), minval=lo, maxval=hi)  # rgb ~ U(low, high)^3
        return _set_colour(base, ids, rgb)


@dataclasses.dataclass(frozen=True)
class PaletteColour:
    """Geoms recoloured from a palette: rgb ~ Uniform{palette} (Colosseum object colour).

    The Colosseum's ``object_color`` draws one colour per target shape, independently
    (``color_same`` false, its configs' default): ``parts`` gives each geom the index of
    the shape it belongs to, so the geoms of one part share a colour and the parts
    differ (``colosseum/variations/object_color.py``).

    Attributes:
      geom_ids: geoms to recolour (e.g. the parts of the manipulated object).
      palette: candidate colours; default The Colosseum's 20-colour library.
      same: one draw for all geoms (one object) rather than one per geom.
      parts: per geom, its part's index (0 .. P-1): one draw per part; overrides ``same``.
    """

    geom_ids: tuple[int, ...]
    palette: tuple[tuple[float, float, float], ...] = PALETTE
    same: bool = True
    parts: tuple[int, ...] = ()

    def __post_init__(self):
        if self.parts and (
            len(self.parts) != len(self.geom_ids)
            or sorted(set(self.parts)) != list(range(max(self.parts) + 1))
        ):
            raise ValueError(
                f"PaletteColour.parts must give each of the {len(self.geom_ids)} geoms a part "
                f"index, the indices 0 .. P-1 all used; got {self.parts}"
            )

    def sample(self, key: jax.Array, base: RenderVariation) -> RenderVariation:
        ids = _ids(self.geom_ids, "PaletteColour")
        palette = np.asarray(self.palette, np.float32).reshape(-1, 3)
        if self.parts:
            n = max(self.parts) + 1
            pick = jax.random.randint(key, (n,), 0, palette.shape[0])  # per part ~ U{0..P-1}
            pick = pick[np.asarray(self.parts)]
        else:
            n = 1 if self.same else ids.size
            pick = jax.random.randint(key, (n,), 0, palette.shape[0])  # index ~ U{0..P-1}
        return _set_colour(base, ids, jnp.asarray(palette)[pick])


def _sample_texture(
    key: jax.Array,
    base: RenderVariation,
    ids: np.ndarray,
    textures: tuple[int, ...],
    period: tuple[float, float],
    same: bool,
) -> RenderVariation:
    """Random procedural texture on geoms ``ids`` (distributions in ProceduralTexture)."""
    k_tex, k_rgb, k_rgb2, k_period = jax.random.split(key, 4)
    n = 1 if same else ids.size
    tex = jnp.asarray(textures, jnp.int32)[jax.random.randint(k_tex, (n,), 0, len(textures))]
    rgb = jax.random.uniform(k_rgb, (n, 3))  # first colour ~ U(0, 1)^3
    rgb2 = jax.random.uniform(k_rgb2, (n, 3))  # second colour ~ U(0, 1)^3
    lo, hi = np.log(period[0]), np.log(period[1])
    scale = jnp.exp(jax.random.uniform(k_period, (n,), minval=lo, maxval=hi))  # log-uniform
    shape = (ids.size,)
    return base.replace(
        geom_rgb=base.geom_rgb.at[ids].set(jnp.broadcast_to(rgb, shape + (3,))),
        geom_rgb2=base.geom_rgb2.at[ids].set(jnp.broadcast_to(rgb2, shape + (3,))),
        geom_texture=base.geom_texture.at[ids].set(jnp.broadcast_to(tex, shape)),
        geom_tex_scale=base.geom_tex_scale.at[ids].set(jnp.broadcast_to(scale, shape)),
    )


def _check_texture_args(textures: tuple[int, ...], period: tuple[float, float], what: str) -> None:
    if not textures or any(t not in _TEXTURES for t in textures):
        raise ValueError(f"{what}.textures must be a non-empty subset of {_TEXTURES}")
    if len(period) != 2 or not 0 < period[0] <= period[1]:
        raise ValueError(f"{what}.period must be (min, max) with 0 < min <= max, got {period}")


@dataclasses.dataclass(frozen=True)
class ProceduralTexture:
    """Geoms given a random procedural texture (Colosseum table texture).

    texture ~ Uniform{textures} (1 checker, 2 stripes, 3 value noise), both
    colours ~ U(0, 1)^3 independently, period ~ log-U(period[0], period[1]) m.
    The Colosseum draws an image from a texture library; a procedural texture
    with random colours and scale is this renderer's equivalent.

    Attributes:
      geom_ids: geoms to texture.
      textures: texture ids to draw from.
      period: (min, max) texture period in metres.
      same: one draw for all geoms rather than one per geom.
    """

    geom_ids: tuple[int, ...]
    textures: tuple[int, ...] = _TEXTURES
    period: tuple[float, float] = (0.02, 0.12)
    same: bool = True

    def sample(self, key: jax.Array, base: RenderVariation) -> RenderVariation:
        ids = _ids(self.geom_ids, "ProceduralTexture")
        _check_texture_args(self.textures, self.period, "ProceduralTexture")
        return _sample_texture(key, base, ids, self.textures, self.period, self.same)


@dataclasses.dataclass(frozen=True)
class BackgroundTexture:
    """The background varied (Colosseum background texture).

    background_rgb (rays that hit nothing) ~ U(0, 1)^3; geoms listed as the
    scene's background (walls, floor outside the table), if any, get a
    procedural texture drawn as in ``ProceduralTexture``. The renderer cannot
    texture rays that miss, so a scene without background geoms varies only in
    the background colour.

    The Colosseum puts one texture, drawn per episode, on the four walls
    (``Wall1`` .. ``Wall4``) and leaves the floor alone
    (``colosseum/variations/background_texture.py``): ``same`` (its default) draws one
    texture for all the geoms listed.

    Attributes:
      geom_ids: the scene's background geoms (may be empty).
      textures: texture ids for those geoms.
      period: (min, max) texture period in metres.
      same: one texture draw for all ``geom_ids`` rather than one per geom.
    """

    geom_ids: tuple[int, ...] = ()
    textures: tuple[int, ...] = _TEXTURES
    period: tuple[float, float] = (0.05, 0.3)
    same: bool = True

    def sample(self, key: jax.Array, base: RenderVariation) -> RenderVariation:
        k_bg, k_geoms = jax.random.split(key)
        out = base.replace(background_rgb=jax.random.uniform(k_bg, (3,)))  # U(0, 1)^3
        if not self.geom_ids:
            return out
        _check_texture_args(self.textures, self.period, "BackgroundTexture")
        ids = _ids(self.geom_ids, "BackgroundTexture")
        return _sample_texture(k_geoms, out, ids, self.textures, self.period, same=self.same)


@dataclasses.dataclass(frozen=True)
class LightColour:
    """Light colour light_rgb ~ U(low, high) per channel (Colosseum: U(0, 0.5)^3).

    Attributes:
      low: lower bound per channel.
      high: upper bound per channel.
    """

    low: tuple[float, float, float] = (0.0, 0.0, 0.0)
    high: tuple[float, float, float] = (0.5, 0.5, 0.5)

    def sample(self, key: jax.Array, base: RenderVariation) -> RenderVariation:
        lo, hi = _rgb3(self.low, "LightColour.low"), _rgb3(self.high, "LightColour.high")
        return base.replace(light_rgb=jax.random.uniform(key, (3,), minval=lo, maxval=hi))


def _camera_indices(cameras: Sequence[int], num_cams: int, what: str) -> np.ndarray:
    idx = np.asarray(cameras, np.int32).reshape(-1)
    if idx.size == 0 or idx.min() < 0 or idx.max() >= num_cams:
        raise ValueError(f"{what}: camera indices {list(idx)} out of range for {num_cams} cameras")
    return idx


@dataclasses.dataclass(frozen=True)
class CameraPose:
    """Random camera pose deltas (Colosseum camera pose), added to the base offsets.

    Per listed camera, independently: position delta ~ U(-pos_range, pos_range)^3
    metres and rotation vector ~ U(-rot_range, rot_range)^3 radians (Colosseum:
    0.1 m and 0.05 rad, its Euler-angle deltas being rotation vectors to first
    order). The Colosseum draws the position delta in the world frame: with
    ``world_to_camera`` (one [3, 3] rotation per listed camera, from
    ``camera_rest_rotation``) it is mapped into the camera frame the renderer's
    offsets live in; without it, it is drawn in the camera frame directly.

    Attributes:
      cameras: indices into the env's camera list.
      pos_range: half width of the position delta, metres.
      rot_range: half width of each rotation-vector component, radians.
      world_to_camera: optional [len(cameras)][3][3] world-to-camera rotations.
    """

    cameras: tuple[int, ...]
    pos_range: float = 0.1
    rot_range: float = 0.05
    world_to_camera: tuple | None = None

    def sample(self, key: jax.Array, base: RenderVariation) -> RenderVariation:
        idx = _camera_indices(self.cameras, base.cam_pos_offset.shape[0], "CameraPose")
        k_pos, k_rot = jax.random.split(key)
        r, a = self.pos_range, self.rot_range
        pos = jax.random.uniform(k_pos, (idx.size, 3), minval=-r, maxval=r)  # U(-r, r)^3
        rot = jax.random.uniform(k_rot, (idx.size, 3), minval=-a, maxval=a)  # U(-a, a)^3
        if self.world_to_camera is not None:
            mats = np.asarray(self.world_to_camera, np.float32)
            if mats.shape != (idx.size, 3, 3):
                raise ValueError(
                    f"CameraPose.world_to_camera must be [{idx.size}, 3, 3], got {mats.shape}"
                )
            pos = jnp.einsum("cij,cj->ci", mats, pos)
        return base.replace(
            cam_pos_offset=base.cam_pos_offset.at[idx].add(pos),
            cam_rot_offset=base.cam_rot_offset.at[idx].add(rot),
        )


@dataclasses.dataclass(frozen=True)
class CameraOffset:
    """A fixed camera displacement (a point mass; DINOv2-DP viewpoint tests).

    The offsets are the renderer's (camera frame, ``RenderVariation``) and are
    added to the base ones; build them from physical descriptions with
    ``parent_offset_to_camera`` and ``mount_rotation_to_camera``. Adding
    rotation vectors composes rotations only approximately; the base offsets
    are zero in a nominal variation.

    Attributes:
      camera: index into the env's camera list.
      pos: position offset in the camera frame, metres.
      rot: rotation vector in the camera frame, radians.
    """

    camera: int
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rot: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def sample(self, key: jax.Array, base: RenderVariation) -> RenderVariation:
        del key
        (i,) = _camera_indices((self.camera,), base.cam_pos_offset.shape[0], "CameraOffset")
        pos, rot = _rgb3(self.pos, "CameraOffset.pos"), _rgb3(self.rot, "CameraOffset.rot")
        return base.replace(
            cam_pos_offset=base.cam_pos_offset.at[i].add(jnp.asarray(pos)),
            cam_rot_offset=base.cam_rot_offset.at[i].add(jnp.asarray(rot)),
        )


def _region(region: Any) -> np.ndarray:
    arr = np.asarray(region, np.float32)
    if arr.shape != (2, 2) or np.any(arr[0] > arr[1]):
        raise ValueError(
            f"Distractors.region must be ((x_min, y_min), (x_max, y_max)) with min <= max, "
            f"got {region!r}"
        )
    return arr


@dataclasses.dataclass(frozen=True)
class Distractors:
    """Distractor objects (Colosseum distractor): spare geoms recoloured and put on the table.

    The renderer cannot add geoms to a compiled model, so the env carries spare
    distractor geoms: small static, non-colliding (contype = conaffinity = 0)
    objects parked out of sight (e.g. under the table) in the nominal look.
    ``count`` of them (The Colosseum's ``num_objects`` summed over a task's spawn
    boundaries: 2 for most tasks, 4 for basketball_in_hoop and move_hanger), a uniform
    random subset, are placed per episode, the rest stay parked (The Colosseum draws
    each episode's objects from its model library). Per placed geom i, independently:

      rgb ~ Uniform{palette} (default The Colosseum's 20-colour library),
      texture ~ Uniform{flat, checker, stripes, noise}, second colour 0.6 * rgb,
      centre (x, y) ~ U(region), redrawn (``tries`` candidates, the first that fits)
        until it keeps ``min_distance`` (The Colosseum's 5 cm) and r_i + r_j from every
        distractor placed before it and r_i + r_a from every ``avoid`` geom a,
      centre z = table_z + rest_height (resting on the table plane),

    r being a geom's bounding radius (``radius``, ``avoid_radius``). This is RLBench's
    ``SpawnBoundary.sample`` with its collision check (``ignore_collisions=False``):
    a distractor neither overlaps another nor the task's objects where the episode
    starts them. A geom with no candidate that fits stays parked, as The Colosseum
    skips an object it cannot place. Keeping clear of the task's objects needs their
    reset positions: ``sample_in`` gets them (``Compose`` hands them on); ``sample``
    alone keeps the spacing between distractors only.

    The placement is applied as ``RenderVariation.geom_pos_offset`` = placement -
    ``parked`` (rendering only: physics never sees the distractors). No yaw is
    drawn (the offset translates). Without ``parked`` the geoms stay where the env put
    them (spare geoms already in view) and only their colour and texture are drawn.
    ``distractor_placement`` reads ``parked`` and ``rest_height`` off a model.

    Attributes:
      geom_ids: the env's N spare distractor geoms.
      palette: candidate colours.
      parked: [N][3] world positions of the geoms in the model (static geoms), or None.
      rest_height: [N] height of each geom's centre above a plane it rests on, metres.
      region: ((x_min, y_min), (x_max, y_max)) world-frame rectangle of the table
        the centres are drawn from (the task's visible table region).
      table_z: height of the table plane.
      count: how many to place per episode (0: all N).
      min_distance: least centre distance between two placed distractors, metres.
      radius: [N] bounding radius of each distractor geom (empty: 0).
      avoid: geom ids the distractors keep clear of (the task's objects).
      avoid_radius: [len(avoid)] their bounding radii.
      tries: candidate positions drawn per distractor.
    """

    geom_ids: tuple[int, ...]
    palette: tuple[tuple[float, float, float], ...] = PALETTE
    parked: tuple[tuple[float, float, float], ...] | None = None
    rest_height: tuple[float, ...] = ()
    region: tuple[tuple[float, float], tuple[float, float]] | None = None
    table_z: float = 0.0
    count: int = 0
    min_distance: float = 0.0
    radius: tuple[float, ...] = ()
    avoid: tuple[int, ...] = ()
    avoid_radius: tuple[float, ...] = ()
    tries: int = 64

    uses_scene = True

    def __post_init__(self):
        if not self.geom_ids:
            raise ValueError(
                "Distractors needs spare distractor geoms from the env: static, "
                "non-colliding (contype=0, conaffinity=0) geoms parked out of sight (e.g. "
                "under the table), listed as the scene's 'distractors' geoms "
                "(lab/suites.py TASK_GEOMS); this env has none"
            )
        n = len(self.geom_ids)
        if not 0 <= self.count <= n:
            raise ValueError(
                f"Distractors.count must lie in 0 .. {n} (the spare geoms), got {self.count}"
            )
        if self.radius and len(self.radius) != n:
            raise ValueError(
                f"Distractors.radius needs one radius per geom ({n}), got {len(self.radius)}"
            )
        if len(self.avoid_radius) != len(self.avoid):
            raise ValueError(
                f"Distractors.avoid_radius needs one radius per avoided geom ({len(self.avoid)}), "
                f"got {len(self.avoid_radius)}"
            )
        if self.min_distance < 0 or self.tries < 1:
            raise ValueError("Distractors: min_distance must be >= 0 and tries >= 1")
        if self.parked is None:
            return
        if np.shape(self.parked) != (n, 3) or np.shape(self.rest_height) != (n,):
            raise ValueError(
                f"Distractors: parked must be [{n}, 3] and rest_height [{n}] (one per geom), "
                f"got {np.shape(self.parked)} and {np.shape(self.rest_height)}"
            )
        if self.region is None:
            raise ValueError("Distractors: placing the geoms (parked given) needs a region")
        _region(self.region)

    def sample(self, key: jax.Array, base: RenderVariation) -> RenderVariation:
        return self.sample_in(key, base, None)

    def sample_in(
        self, key: jax.Array, base: RenderVariation, geom_xpos: jax.Array | None
    ) -> RenderVariation:
        """One episode's distractors; ``geom_xpos`` [G, 3]: the reset state's geom centres
        (None: nothing to avoid but each other)."""
        ids = _ids(self.geom_ids, "Distractors")
        n = self.count or ids.size
        palette = jnp.asarray(np.asarray(self.palette, np.float32).reshape(-1, 3))
        k_col, k_tex, k_pos, k_pick = jax.random.split(key, 4)
        # which n of the N spares show this episode (a uniform subset, in random order)
        pick = jax.random.permutation(k_pick, ids.size)[:n] if n < ids.size else np.arange(n)
        chosen = jnp.asarray(ids)[pick]
        rgb = palette[jax.random.randint(k_col, (n,), 0, palette.shape[0])]
        tex = jax.random.randint(k_tex, (n,), 0, 4)  # U{flat, checker, stripes, noise}
        out = _set_colour(base, chosen, rgb)
        out = out.replace(geom_texture=out.geom_texture.at[chosen].set(tex))
        if self.parked is None:
            return out
        lo, hi = _region(self.region)
        radius = jnp.asarray(np.asarray(self.radius or (0.0,) * ids.size, np.float32))[pick]
        if geom_xpos is not None and self.avoid:
            obstacles = jnp.asarray(geom_xpos)[np.asarray(self.avoid), :2]
            clear = jnp.asarray(self.avoid_radius, jnp.float32)
        else:
            obstacles, clear = jnp.zeros((0, 2)), jnp.zeros((0,), jnp.float32)
        cand = jax.random.uniform(k_pos, (n, self.tries, 2), minval=lo, maxval=hi)  # U(region)
        placed_xy, placed_ok = [], []
        for i in range(n):  # sequential: each keeps clear of those placed before it
            c = cand[i]  # [K, 2]
            fits = jnp.ones((self.tries,), bool)
            if obstacles.shape[0]:
                d = jnp.linalg.norm(c[:, None] - obstacles[None], axis=-1)  # [K, A]
                fits &= jnp.all(d >= radius[i] + clear[None], axis=-1)
            for j in range(i):
                need = jnp.maximum(self.min_distance, radius[i] + radius[j])
                d = jnp.linalg.norm(c - placed_xy[j][None], axis=-1)
                fits &= (d >= need) | ~placed_ok[j]
            first = jnp.argmax(fits)
            placed_xy.append(c[first])
            placed_ok.append(fits[first])
        xy, ok = jnp.stack(placed_xy), jnp.stack(placed_ok)
        z = self.table_z + jnp.asarray(self.rest_height, jnp.float32)[pick]  # on the table
        placed = jnp.concatenate([xy, z[:, None]], axis=-1)
        parked = jnp.asarray(self.parked, jnp.float32)[pick]
        offset = jnp.where(ok[:, None], placed - parked, 0.0)
        return out.replace(geom_pos_offset=out.geom_pos_offset.at[chosen].set(offset))


def half_height(gtype: int, size: np.ndarray, xmat: np.ndarray, name: str) -> float:
    """Extent of a geom below its centre along world z (its centre's height when resting)."""
    up, gtype = xmat[2], int(gtype)  # world z in the geom frame
    if gtype == int(mujoco.mjtGeom.mjGEOM_SPHERE):
        return float(size[0])
    if gtype == int(mujoco.mjtGeom.mjGEOM_CAPSULE):  # radius + half length * |cos tilt|
        return float(size[0] + size[1] * abs(up[2]))
    if gtype == int(mujoco.mjtGeom.mjGEOM_ELLIPSOID):  # support function along z
        return float(np.linalg.norm(up * size))
    if gtype == int(mujoco.mjtGeom.mjGEOM_BOX):
        return float(np.sum(np.abs(up) * size))
    if gtype == int(mujoco.mjtGeom.mjGEOM_CYLINDER):  # radius * |sin tilt| + half length * |cos|
        return float(size[0] * np.hypot(up[0], up[1]) + size[1] * abs(up[2]))
    raise ValueError(
        f"geom {name!r}: only spheres, capsules, cylinders, ellipsoids and boxes have a "
        "closed-form extent"
    )


def distractor_placement(
    mj_model: mujoco.MjModel, geom_ids: Sequence[int]
) -> tuple[tuple[tuple[float, float, float], ...], tuple[float, ...]]:
    """Parked positions and resting heights of spare distractor geoms (``Distractors``).

    Args:
      mj_model: the env's model.
      geom_ids: [N] static geoms (on the world body or a body welded to it).

    Returns:
      (parked [N][3], rest_height [N]): each geom's world position in the model and
      the height of its centre above a horizontal plane it rests on, at its model
      orientation.

    Raises:
      ValueError: on a geom that moves (its parked position would not be fixed) or
        of a type without a closed-form extent.
    """
    data = mujoco.MjData(mj_model)
    mujoco.mj_kinematics(mj_model, data)
    parked, heights = [], []
    for gid in _ids(geom_ids, "distractor_placement"):
        name = mj_model.geom(gid).name
        if mj_model.body_weldid[mj_model.geom_bodyid[gid]] != 0:
            raise ValueError(f"distractor geom {name!r} must be static (welded to the world)")
        xmat = data.geom_xmat[gid].reshape(3, 3)
        heights.append(half_height(mj_model.geom_type[gid], mj_model.geom_size[gid], xmat, name))
        parked.append(tuple(float(v) for v in data.geom_xpos[gid]))
    return tuple(parked), tuple(heights)


@dataclasses.dataclass(frozen=True)
class Compose:
    """Several factors applied in order, each with its own key (e.g. colour x camera pose)."""

    factors: tuple[Any, ...]

    def sample(
        self, key: jax.Array, base: RenderVariation, geom_xpos: jax.Array | None = None
    ) -> RenderVariation:
        """``geom_xpos``: the reset state's geom centres [G, 3], for factors that use the
        scene (``Factor``); without them those factors draw as ``sample`` does."""
        for i, factor in enumerate(self.factors):
            k = jax.random.fold_in(key, i)
            if geom_xpos is not None and getattr(factor, "uses_scene", False):
                base = factor.sample_in(k, base, geom_xpos)
            elif isinstance(factor, Compose):
                base = factor.sample(k, base, geom_xpos)
            else:
                base = factor.sample(k, base)
        return base


def leaf_factors(factor: Any) -> tuple[Any, ...]:
    """The factors a factor applies, with ``Compose`` unpacked (recursively)."""
    if isinstance(factor, Compose):
        return tuple(f for sub in factor.factors for f in leaf_factors(sub))
    return (factor,)


def draws_textures(factor: Any) -> bool:
    """Whether ``factor`` can give geoms a procedural texture, so that its renders need
    cameras that draw textures (``render.Cameras.textures``)."""
    return any(
        isinstance(f, (ProceduralTexture, Distractors))
        or (isinstance(f, BackgroundTexture) and bool(f.geom_ids))
        for f in leaf_factors(factor)
    )


# -- camera offsets from physical descriptions ------------------------------------------


def _camera_id(mj_model: mujoco.MjModel, camera: str) -> int:
    cam_id = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if cam_id < 0:
        names = [mj_model.camera(i).name for i in range(mj_model.ncam)]
        raise ValueError(f"camera {camera!r} not in the model; cameras: {names}")
    return int(cam_id)


def _quat_to_mat(quat: np.ndarray) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, np.float64))
    return mat.reshape(3, 3)


def euler_to_rotvec(euler: Sequence[float], seq: str = "XYZ") -> np.ndarray:
    """Rotation vector [3] of Euler angles (radians) in MuJoCo's ``seq`` convention
    (upper case intrinsic, lower case extrinsic)."""
    quat = np.zeros(4)
    mujoco.mju_euler2Quat(quat, np.asarray(euler, np.float64), seq)
    vel = np.zeros(3)
    mujoco.mju_quat2Vel(vel, quat, 1.0)
    return vel


def parent_offset_to_camera(
    mj_model: mujoco.MjModel, camera: str, offset: Sequence[float]
) -> np.ndarray:
    """A translation given in the camera's parent-body frame, as a camera-frame offset.

    E.g. "the scene camera lowered 9 cm" is (0, 0, -0.09) in the world frame
    (the parent of a fixed camera), "the tool camera's bar 10 cm shorter" is
    (0, 0, -0.10) along the tool body's bar axis. Exact for any pose of the
    parent body, since the camera is rigidly attached to it.

    Returns:
      [3] float32 offset for ``RenderVariation.cam_pos_offset``.
    """
    rot = _quat_to_mat(mj_model.cam_quat[_camera_id(mj_model, camera)])  # camera in parent
    return (rot.T @ np.asarray(offset, np.float64)).astype(np.float32)


def mount_rotation_to_camera(
    mj_model: mujoco.MjModel, camera: str, rotvec: Sequence[float]
) -> tuple[np.ndarray, np.ndarray]:
    """Camera offsets of rotating the camera's parent body about its own origin.

    A camera rigidly mounted on a body at position c (parent frame) with
    orientation R_c moves, when the body frame is rotated by Q (rotation vector
    ``rotvec``, parent frame), to Q c with orientation Q R_c. In the renderer's
    camera-frame offsets that is pos = R_c^T (Q - I) c and rot = R_c^T q. For
    "the tool's TCP axes rotated by 5 deg", the parent is the tool body and its
    origin the TCP.

    Returns:
      (pos [3], rot [3]) float32 offsets for ``RenderVariation``.
    """
    cam_id = _camera_id(mj_model, camera)
    rot_c = _quat_to_mat(mj_model.cam_quat[cam_id])
    q = np.asarray(rotvec, np.float64)
    angle = np.linalg.norm(q)
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, q / angle if angle > 0 else np.array([1.0, 0, 0]), angle)
    mat = _quat_to_mat(quat)
    pos = rot_c.T @ ((mat - np.eye(3)) @ np.asarray(mj_model.cam_pos[cam_id], np.float64))
    return pos.astype(np.float32), (rot_c.T @ q).astype(np.float32)


def camera_rest_rotation(mj_model: mujoco.MjModel, camera: str) -> np.ndarray:
    """World-to-camera rotation [3, 3] at the model's reference pose ``qpos0``
    (for ``CameraPose.world_to_camera``; exact for fixed cameras)."""
    data = mujoco.MjData(mj_model)
    mujoco.mj_forward(mj_model, data)
    xmat = data.cam_xmat[_camera_id(mj_model, camera)].reshape(3, 3)
    return xmat.T.astype(np.float32)
