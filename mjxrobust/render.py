"""Batched ray-cast cameras over `mujoco.mjx.ray`: rgb, depth and segmentation.

Camera model. Every camera is an ideal pinhole at the MuJoCo camera frame
(`data.cam_xpos`, `data.cam_xmat`, filled in by `mjx.forward` or by
`mjx.camlight`), moved by the variation's camera offsets. As in MuJoCo, the
camera looks along its local -z axis, with +x to the right of the image and +y
up. The vertical field of view is `mj_model.cam_fovy` (degrees; MuJoCo derives
it from `focal` and `sensorsize` when those are given) and the horizontal one
follows from the aspect ratio `width / height`, so pixels are square. One ray
passes through the centre of each pixel; row 0 is the top of the image and
column 0 its left edge.
For pixel (row i, column j) of an H x W image, the ray direction in the camera
frame is, before normalisation,

    x = (2 (j + 0.5) / W - 1) * tan(fovy / 2) * W / H
    y = (1 - 2 (i + 0.5) / H) * tan(fovy / 2)
    z = -1.

Rendering. `mjx.ray` gives the distance and the geom id of the first hit per
ray. The surface normal is then computed analytically from the hit geom's type
and size in its local frame, the albedo comes from a procedural texture on the
geom's local hit coordinates (so it moves with the body), and the colour is
Lambert + ambient shading under one directional light. Geoms are drawn at
`data.geom_xpos` plus the variation's per-geom world-frame position offset, so
a variation can move rendering-only objects (e.g. spare distractor geoms)
without touching physics; their texture moves with them. Depth is the distance
along each ray (not the z-depth of OpenGL-style renderers) and +inf where the
ray hits nothing; segmentation holds the hit geom id, -1 for none. Everything
that changes the picture (colours, textures, light, geom and camera pose
offsets) is a `RenderVariation` pytree, so a sweep over variations is a `vmap`.

Limitations, mostly inherited from `mjx.ray`: cylinder, height-field and SDF geoms are
never hit (they are invisible), geoms whose rgba (or material rgba) alpha is 0
are invisible, and mesh geoms are shaded with a normal that faces the camera
(flat, no per-triangle normals). Only perspective cameras are supported; a
camera's principal point (`cam_intrinsic`) is taken to be the image centre.
"""

import functools
import os
import warnings
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

_NGROUP = mujoco.mjNGROUP  # number of geom groups (6)
# Geom group of spare rendering-only geoms (e.g. distractor objects parked out of sight)
# that a variation brings into view. `make_cameras`' default mask hides it, so nominal
# renders cast no rays at them; `show_groups` reveals it where a variation needs it.
SPARE_GROUP = 4
_TEX_FLAT, _TEX_CHECKER, _TEX_STRIPES, _TEX_NOISE = 0, 1, 2, 3
# Texture lookups are displaced outwards along the surface normal by this
# fraction of the texture period, so that a face lying exactly on a texture
# cell boundary (e.g. a plane at z = 0) picks one cell consistently instead of
# flickering with float rounding.
_TEX_NUDGE = 1e-3
# Geom type codes as plain ints (comparing traced arrays with the enum does not
# broadcast).
_PLANE = int(mujoco.mjtGeom.mjGEOM_PLANE)
_SPHERE = int(mujoco.mjtGeom.mjGEOM_SPHERE)
_CAPSULE = int(mujoco.mjtGeom.mjGEOM_CAPSULE)
_ELLIPSOID = int(mujoco.mjtGeom.mjGEOM_ELLIPSOID)
_BOX = int(mujoco.mjtGeom.mjGEOM_BOX)
_UNSUPPORTED_TYPES = {
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    int(mujoco.mjtGeom.mjGEOM_HFIELD): "hfield",
    int(mujoco.mjtGeom.mjGEOM_SDF): "sdf",
}


@struct.dataclass
class Cameras:
    """Static description of the cameras to render, built by `make_cameras`.

    Attributes:
        cam_ids: [C] camera ids in the model, as a tuple of ints (static; a
            tuple rather than an array so the pytree metadata stays hashable
            under `jit`; use `np.asarray(cameras.cam_ids)` for an array).
        height: image height H in pixels (static).
        width: image width W in pixels (static).
        rays_cam: [C, H, W, 3] float32 unit ray directions in each camera's
            own frame (-z forward, +y up, +x right).
        geomgroup: per-group visibility mask of length 6 passed to `mjx.ray`
            (static); groups with 0 are not seen by the cameras.
        names: [C] camera names, in the order of `cam_ids` (static).
        textures: whether the variation's procedural textures are drawn (static).
            Off, every hit takes its geom's flat colour and the renderer skips the
            texture maths (value noise alone is eight hashed lattice points per
            pixel); an env's cameras keep them off until a variation that textures
            geoms needs them (`show_textures`).
    """

    cam_ids: tuple[int, ...] = struct.field(pytree_node=False)
    height: int = struct.field(pytree_node=False)
    width: int = struct.field(pytree_node=False)
    rays_cam: jax.Array  # [C, H, W, 3] float32
    geomgroup: tuple[int, ...] = struct.field(pytree_node=False, default=(1, 1, 1, 0, 0, 0))
    names: tuple[str, ...] = struct.field(pytree_node=False, default=())
    textures: bool = struct.field(pytree_node=False, default=True)

    @property
    def num_cams(self) -> int:
        """Number of cameras C."""
        return len(self.cam_ids)


@struct.dataclass
class RenderVariation:
    """Everything that changes the picture, as data (one variation per env).

    Attributes:
        geom_rgb: [G, 3] float32 in [0, 1], base colour per geom.
        geom_rgb2: [G, 3] float32 in [0, 1], second texture colour per geom.
        geom_texture: [G] int32 texture per geom: 0 flat (`geom_rgb`), 1 checker,
            2 stripes (along local x), 3 smooth value noise blending the colours.
        geom_tex_scale: [G] float32 texture period in metres (must be > 0).
        light_dir: [3] direction the light travels, world frame (normalised
            inside `render`).
        light_rgb: [3] light colour.
        ambient: [3] ambient light colour.
        background_rgb: [3] colour of rays that hit nothing (not shaded).
        cam_pos_offset: [C, 3] translation added to each camera position,
            expressed in the camera's own (unrotated) frame, metres; e.g.
            (0, 0, -d) moves the camera forward by d.
        cam_rot_offset: [C, 3] rotation vector (axis * angle, radians) in the
            camera's own frame; the rotated frame is `cam_xmat @ R(offset)`.
        geom_pos_offset: [G, 3] translation added to each geom's world position
            (`data.geom_xpos`) before rendering, world frame, metres. Rendering
            only: physics never reads it, and cameras attached to a body do not
            follow the body's geoms.
    """

    geom_rgb: jax.Array  # [G, 3] float32
    geom_rgb2: jax.Array  # [G, 3] float32
    geom_texture: jax.Array  # [G] int32
    geom_tex_scale: jax.Array  # [G] float32
    light_dir: jax.Array  # [3] float32
    light_rgb: jax.Array  # [3] float32
    ambient: jax.Array  # [3] float32
    background_rgb: jax.Array  # [3] float32
    cam_pos_offset: jax.Array  # [C, 3] float32
    cam_rot_offset: jax.Array  # [C, 3] float32
    geom_pos_offset: jax.Array  # [G, 3] float32


@struct.dataclass
class Frames:
    """Rendered images of all cameras.

    Attributes:
        rgb: [C, H, W, 3] uint8 shaded colour.
        depth: [C, H, W] float32 distance along the ray from the camera origin
            to the hit, metres; `+inf` where the ray hits nothing.
        seg: [C, H, W] int32 id of the geom hit, -1 where nothing is hit.
    """

    rgb: jax.Array  # [C, H, W, 3] uint8
    depth: jax.Array  # [C, H, W] float32
    seg: jax.Array  # [C, H, W] int32


def _pinhole_rays(fovy_deg: float, height: int, width: int) -> np.ndarray:
    """Unit ray directions through pixel centres in the camera frame, [H, W, 3]."""
    half_h = np.tan(np.deg2rad(fovy_deg) / 2.0)
    half_w = half_h * width / height
    x = (2.0 * (np.arange(width) + 0.5) / width - 1.0) * half_w
    y = (1.0 - 2.0 * (np.arange(height) + 0.5) / height) * half_h
    xx, yy = np.meshgrid(x, y)  # [H, W] each
    rays = np.stack([xx, yy, -np.ones_like(xx)], axis=-1)
    return (rays / np.linalg.norm(rays, axis=-1, keepdims=True)).astype(np.float32)


def _warn_invisible_geoms(mj_model: mujoco.MjModel, geomgroup: tuple[int, ...]) -> None:
    """Warns about visible-group geoms of a type that `mjx.ray` never hits."""
    groups = np.clip(mj_model.geom_group, 0, _NGROUP - 1)
    shown = np.asarray(geomgroup, dtype=bool)[groups]
    for gtype, gname in _UNSUPPORTED_TYPES.items():
        ids = np.nonzero(shown & (mj_model.geom_type == gtype))[0]
        if ids.size:
            warnings.warn(
                f"geoms {ids.tolist()} are of type {gname}, which mjx.ray does not "
                "intersect; they will be invisible to the cameras",
                stacklevel=3,
            )


def make_cameras(
    mj_model: mujoco.MjModel,
    names: Sequence[str],
    height: int,
    width: int,
    geomgroup: Sequence[int] = (1, 1, 1, 0, 0, 0),
    textures: bool = True,
) -> Cameras:
    """Builds the static camera description for `render`.

    Args:
        mj_model: the MuJoCo model holding the cameras.
        names: [C] camera names, in the order the images are returned.
        height: image height H in pixels, >= 1.
        width: image width W in pixels, >= 1.
        geomgroup: visibility per geom group (6 entries, 1 visible, 0 hidden);
            by default groups 0-2 are visible and 3-5 hidden: 3 holds collision-only
            geoms, `SPARE_GROUP` (4) spare geoms that only some variations show.
        textures: draw the variation's procedural textures (`Cameras.textures`).

    Returns:
        The `Cameras`, with rays of shape [C, H, W, 3].

    Raises:
        ValueError: on an unknown camera name (the message lists the model's
            cameras), an empty `names`, a non-perspective camera, an image size
            below 1 or a `geomgroup` that is not 6 entries long.
    """
    if isinstance(names, str):
        names = (names,)
    if not names:
        raise ValueError("make_cameras needs at least one camera name")
    if int(height) != height or int(width) != width or height < 1 or width < 1:
        raise ValueError(f"height and width must be integers >= 1, got {height} x {width}")
    geomgroup = tuple(int(bool(g)) for g in geomgroup)
    if len(geomgroup) != _NGROUP:
        raise ValueError(f"geomgroup must have {_NGROUP} entries, got {len(geomgroup)}")
    available = [mj_model.camera(i).name for i in range(mj_model.ncam)]
    cam_ids = []
    for name in names:
        cam_id = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_CAMERA, name)
        if cam_id < 0:
            raise ValueError(f"camera {name!r} not in the model; available cameras: {available}")
        if mj_model.cam_projection[cam_id] != mujoco.mjtProjection.mjPROJ_PERSPECTIVE:
            raise ValueError(f"camera {name!r} is not a perspective camera")
        cam_ids.append(int(cam_id))
    _warn_invisible_geoms(mj_model, geomgroup)
    height, width = int(height), int(width)
    rays = np.stack([_pinhole_rays(mj_model.cam_fovy[i], height, width) for i in cam_ids])
    return Cameras(
        cam_ids=tuple(cam_ids),
        height=height,
        width=width,
        rays_cam=jnp.asarray(rays),
        geomgroup=geomgroup,
        names=tuple(names),
        textures=bool(textures),
    )


def show_groups(cameras: Cameras, groups: Sequence[int]) -> Cameras:
    """`cameras` that also see the geom groups `groups` (e.g. `SPARE_GROUP`).

    `mjx.ray` filters geoms by group statically, so each hidden group costs the
    renderer nothing; showing one adds its geoms to every ray's tests.

    Raises:
        ValueError: on a group outside 0-5.
    """
    bad = [g for g in groups if not 0 <= int(g) < _NGROUP]
    if bad:
        raise ValueError(f"geom groups must lie in 0-{_NGROUP - 1}, got {bad}")
    mask = list(cameras.geomgroup)
    for g in groups:
        mask[int(g)] = 1
    return cameras.replace(geomgroup=tuple(mask))


def show_textures(cameras: Cameras) -> Cameras:
    """`cameras` that also draw the variation's procedural textures (`Cameras.textures`)."""
    return cameras.replace(textures=True)


def default_variation(mj_model: mujoco.MjModel, num_cams: int) -> RenderVariation:
    """The model's own colours, flat textures, a default light, no camera offsets.

    Args:
        mj_model: the MuJoCo model; geom colours come from the geom's material
            rgba when it has one (`geom_matid >= 0`), else from `geom_rgba`.
        num_cams: number of cameras C the variation will be rendered with.

    Returns:
        A `RenderVariation` with G = `mj_model.ngeom` geoms: `geom_rgb2` is
        0.6 * `geom_rgb` (so switching a texture on gives a visible pattern),
        texture period 0.1 m, a white-ish light travelling down and slightly
        tilted, ambient 0.3, dark grey background and zero camera and geom
        offsets.
    """
    matid = mj_model.geom_matid
    # a model without materials has an empty mat_rgba: index a stand-in row then
    mat_rgba = mj_model.mat_rgba if mj_model.nmat else np.zeros((1, 4), np.float32)
    rgb = np.where(
        (matid >= 0)[:, None],
        mat_rgba[np.maximum(matid, 0), :3],
        mj_model.geom_rgba[:, :3],
    )
    rgb = jnp.asarray(rgb, dtype=jnp.float32)
    ngeom = mj_model.ngeom
    return RenderVariation(
        geom_rgb=rgb,
        geom_rgb2=0.6 * rgb,
        geom_texture=jnp.zeros((ngeom,), jnp.int32),
        geom_tex_scale=jnp.full((ngeom,), 0.1, jnp.float32),
        light_dir=jnp.array([0.3, 0.2, -1.0], jnp.float32),
        light_rgb=jnp.full((3,), 0.7, jnp.float32),
        ambient=jnp.full((3,), 0.3, jnp.float32),
        background_rgb=jnp.full((3,), 0.2, jnp.float32),
        cam_pos_offset=jnp.zeros((num_cams, 3), jnp.float32),
        cam_rot_offset=jnp.zeros((num_cams, 3), jnp.float32),
        geom_pos_offset=jnp.zeros((ngeom, 3), jnp.float32),
    )


def _check_variation(ngeom: int, num_cams: int, variation: RenderVariation) -> None:
    """Raises ValueError when a variation field's shape does not fit the scene."""
    expected = {
        "geom_rgb": (ngeom, 3),
        "geom_rgb2": (ngeom, 3),
        "geom_texture": (ngeom,),
        "geom_tex_scale": (ngeom,),
        "light_dir": (3,),
        "light_rgb": (3,),
        "ambient": (3,),
        "background_rgb": (3,),
        "cam_pos_offset": (num_cams, 3),
        "cam_rot_offset": (num_cams, 3),
        "geom_pos_offset": (ngeom, 3),
    }
    for field, shape in expected.items():
        got = tuple(jnp.shape(getattr(variation, field)))
        if got != shape:
            raise ValueError(
                f"RenderVariation.{field}: expected shape {shape} (G={ngeom} geoms, "
                f"C={num_cams} cameras), got {got}"
            )


def rotvec_to_mat(rotvec: jax.Array) -> jax.Array:
    """Rotation matrix of a rotation vector (Rodrigues), safe at zero angle.

    Args:
        rotvec: [3] axis * angle, radians.

    Returns:
        [3, 3] rotation matrix R, so that R @ v rotates v about the axis.
    """
    theta2 = jnp.sum(rotvec**2)
    small = theta2 < 1e-8
    theta = jnp.sqrt(jnp.where(small, 1.0, theta2))
    # sin(t)/t and (1 - cos(t))/t^2, by their Taylor series near t = 0.
    a = jnp.where(small, 1.0 - theta2 / 6.0, jnp.sin(theta) / theta)
    b = jnp.where(small, 0.5 - theta2 / 24.0, (1.0 - jnp.cos(theta)) / theta**2)
    x, y, z = rotvec
    k = jnp.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]], dtype=rotvec.dtype)
    return jnp.eye(3, dtype=rotvec.dtype) + a * k + b * (k @ k)


def _normalize(v: jax.Array) -> jax.Array:
    """Normalises the last axis, leaving (near-)zero vectors finite."""
    return v / jnp.maximum(jnp.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


# How the local normal follows from a local surface point p (see _normal_params).
_N_PLANE, _N_ROUND, _N_BOX = 0, 1, 2  # anything else: the fallback normal


def _normal_params(gtype: jax.Array, size: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Per-geom parameters of the analytic normal, computed once per geom.

    Round geoms share one formula, n ~ (p - (0, 0, clip(p_z, -h, h))) * w:
    sphere (h = 0, w = 1), ellipsoid (h = 0, w = 1 / size^2, the gradient of the
    implicit) and capsule (h = half length, w = 1: radial on the side, from the
    cap centre on the caps). A box takes the axis of largest |p| * w with
    w = 1 / size; a plane is +z.

    Args:
        gtype: [G] int geom types (`mujoco.mjtGeom`).
        size: [G, 3] geom sizes.

    Returns:
        kind [G] int32 (`_N_*`, -1 for the fallback), h [G] and w [G, 3].
    """
    is_round = (gtype == _SPHERE) | (gtype == _ELLIPSOID) | (gtype == _CAPSULE)
    kind = jnp.select(
        [gtype == _PLANE, is_round, gtype == _BOX], [_N_PLANE, _N_ROUND, _N_BOX], -1
    ).astype(jnp.int32)
    h = jnp.where(gtype == _CAPSULE, size[:, 1], 0.0)
    safe = jnp.maximum(size, 1e-12)
    w = jnp.where((gtype == _ELLIPSOID)[:, None], 1.0 / safe**2, 1.0)
    w = jnp.where((gtype == _BOX)[:, None], 1.0 / safe, w)
    return kind, h, w


def _normal_from_params(
    kind: jax.Array, h: jax.Array, w: jax.Array, p: jax.Array, fallback: jax.Array
) -> jax.Array:
    """Unit local normals [P, 3] from per-point kind [P], h [P], w [P, 3], p [P, 3]."""
    axis_point = jnp.clip(p[:, 2], -h, h)
    rounded = (p - axis_point[:, None] * jnp.array([0.0, 0.0, 1.0], p.dtype)) * w
    ratio = jnp.abs(p) * w
    box = jnp.where(ratio >= jnp.max(ratio, axis=-1, keepdims=True), jnp.sign(p), 0.0)
    plane = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0], p.dtype), p.shape)
    k = kind[:, None]
    normal = jnp.select(
        [k == _N_PLANE, k == _N_ROUND, k == _N_BOX], [plane, rounded, box], fallback
    )
    return _normalize(normal)


def local_normal(gtype: jax.Array, size: jax.Array, p: jax.Array, fallback: jax.Array) -> jax.Array:
    """Outward unit surface normal of a primitive at a point on it, local frame.

    Args:
        gtype: [P] int geom type (`mujoco.mjtGeom`).
        size: [P, 3] geom size (`geom_size`).
        p: [P, 3] surface point in the geom's local frame.
        fallback: [P, 3] normal for types without an analytic one (meshes).

    Returns:
        [P, 3] unit normals: plane +z; sphere p/|p|; capsule radial on the side,
        from the cap centre on the caps; ellipsoid the gradient of the implicit,
        p / size^2; box the axis of the face with largest |p / size|.
    """
    kind, h, w = _normal_params(gtype, size)
    return _normal_from_params(kind, h, w, p, fallback)


def _hash3(cell: jax.Array) -> jax.Array:
    """Pseudo-random value in [0, 1) per integer lattice point, [..., 3] -> [...]."""
    u = jax.lax.bitcast_convert_type(cell.astype(jnp.int32), jnp.uint32)
    h = u[..., 0] * jnp.uint32(0x8DA6B343)
    h = h ^ (u[..., 1] * jnp.uint32(0xD8163841))
    h = h ^ (u[..., 2] * jnp.uint32(0xCB1AB31F))
    h = (h ^ (h >> 13)) * jnp.uint32(0x5BD1E995)
    h = h ^ (h >> 15)
    return (h >> 8).astype(jnp.float32) * (1.0 / (1 << 24))


_CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], np.float32)


def value_noise(q: jax.Array) -> jax.Array:
    """Smooth 3-D value noise in [0, 1], trilinear with smoothstep fade.

    Args:
        q: [..., 3] coordinates in units of the noise period.

    Returns:
        [...] noise values; continuous in q, equal to a hashed lattice value at
        integer points.
    """
    base = jnp.floor(q)
    f = q - base
    w = f * f * (3.0 - 2.0 * f)  # smoothstep fade per axis
    corners = base[..., None, :] + _CORNERS  # [..., 8, 3]
    weights = jnp.prod(jnp.where(_CORNERS > 0, w[..., None, :], 1.0 - w[..., None, :]), axis=-1)
    return jnp.sum(_hash3(corners) * weights, axis=-1)


def texture_weight(texture: jax.Array, q: jax.Array) -> jax.Array:
    """Blend weight of the second colour for each texture, [...] in [0, 1].

    Args:
        texture: [...] int texture id (0 flat, 1 checker, 2 stripes, 3 noise).
        q: [..., 3] local hit coordinates divided by the texture period.

    Returns:
        [...] weight w; the albedo is rgb + w * (rgb2 - rgb). Flat gives 0,
        checker the parity of floor(x)+floor(y)+floor(z), stripes the parity of
        floor(x), noise the value noise. All are computed, one is selected.
    """
    cell = jnp.floor(q)
    checker = jnp.mod(jnp.sum(cell, axis=-1), 2.0)
    stripes = jnp.mod(cell[..., 0], 2.0)
    noise = value_noise(q)
    return jnp.select(
        [texture == _TEX_CHECKER, texture == _TEX_STRIPES, texture == _TEX_NOISE],
        [checker, stripes, noise],
        jnp.zeros_like(noise),
    )


def _camera_poses(
    data: mjx.Data, cameras: Cameras, variation: RenderVariation
) -> tuple[jax.Array, jax.Array]:
    """Camera origins [C, 3] and rotations [C, 3, 3] with the offsets applied."""
    ids = np.asarray(cameras.cam_ids)
    xpos, xmat = data.cam_xpos[ids], data.cam_xmat[ids]
    pos = xpos + jnp.einsum("cij,cj->ci", xmat, variation.cam_pos_offset)
    rot = xmat @ jax.vmap(rotvec_to_mat)(variation.cam_rot_offset)
    return pos, rot


def _shade(
    variation: RenderVariation,
    gid: jax.Array,
    p_local: jax.Array,
    n_local: jax.Array,
    n_world: jax.Array,
    textures: bool = True,
) -> jax.Array:
    """Textured (or, with ``textures`` off, flat) Lambert + ambient colour of hits,
    [P, 3] float32 in [0, 1]."""
    albedo = variation.geom_rgb[gid]
    if textures:
        inv_period = 1.0 / jnp.maximum(variation.geom_tex_scale, 1e-6)  # [G], per geom
        q = p_local * inv_period[gid][:, None] + _TEX_NUDGE * n_local
        w = texture_weight(variation.geom_texture[gid], q)[:, None]
        albedo = albedo + w * (variation.geom_rgb2[gid] - albedo)
    lambert = jnp.maximum(n_world @ -_normalize(variation.light_dir), 0.0)[:, None]
    return jnp.clip(albedo * (variation.ambient + variation.light_rgb * lambert), 0.0, 1.0)


def _render_camera(
    model: mjx.Model,
    data: mjx.Data,
    geomgroup: tuple[int, ...],
    textures: bool,
    variation: RenderVariation,
    pos: jax.Array,
    rot: jax.Array,
    rays_cam: jax.Array,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Renders one camera: rgb [P, 3] uint8, depth [P], seg [P] for P pixels."""
    vec = rays_cam.reshape(-1, 3) @ rot.T  # [P, 3] world-frame unit rays
    ray_fn = functools.partial(mjx.ray, model, data, pos, geomgroup=geomgroup)
    dist, gid = jax.vmap(ray_fn)(vec)
    hit = gid >= 0
    g = jnp.maximum(gid, 0)
    # Per geom, once per camera: camera origin in the geom frame, normal params.
    origin = jnp.einsum("gji,gj->gi", data.geom_xmat, pos - data.geom_xpos)
    kind, h, w = _normal_params(jnp.asarray(model.geom_type, jnp.int32), model.geom_size)
    xmat = data.geom_xmat[g]  # [P, 3, 3]
    v_local = jnp.einsum("pji,pj->pi", xmat, vec)
    p_local = origin[g] + jnp.maximum(dist, 0.0)[:, None] * v_local
    n_local = _normal_from_params(kind[g], h[g], w[g], p_local, -v_local)
    n_world = jnp.einsum("pij,pj->pi", xmat, n_local)
    # Two-sided shading: a normal facing away from the camera (e.g. the inside
    # of a geom seen from within) is flipped, so back faces are lit like front
    # faces instead of going black. Texture lookups keep the outward normal.
    facing_away = jnp.sum(n_world * vec, axis=-1, keepdims=True) > 0
    n_world = jnp.where(facing_away, -n_world, n_world)
    colour = _shade(variation, g, p_local, n_local, n_world, textures)
    colour = jnp.where(hit[:, None], colour, variation.background_rgb)
    rgb = jnp.round(colour * 255.0).astype(jnp.uint8)
    depth = jnp.where(hit, dist, jnp.inf).astype(jnp.float32)
    return rgb, depth, gid.astype(jnp.int32)


CAMERA_LOOPS = ("auto", "side-by-side", "in-turn")


def camera_loop() -> str:
    """How ``render`` draws an env's cameras: "side-by-side" (``vmap``) or "in-turn"
    (``lax.map``), read when a render is traced.

    ``MJXROBUST_CAMERA_LOOP`` picks one; "auto" (the default) draws them side by side on
    an accelerator and in turn on a CPU. A ray's per-geom intermediates are the
    renderer's whole scratch, and side by side the cameras hold C times as much: on a
    2-core CPU four 64x64 tabletop cameras over 32 envs took 673 MB under ``vmap`` and
    170 MB in turn, and rendered 1.75 times faster in turn; on a GPU side by side is the
    faster (``docs/benchmarks.md``). Set "in-turn" where device memory is what limits a
    run (a large evaluation batch of four-camera scenes).
    """
    choice = os.environ.get("MJXROBUST_CAMERA_LOOP", "auto")
    if choice not in CAMERA_LOOPS:
        raise ValueError(f"MJXROBUST_CAMERA_LOOP must be one of {CAMERA_LOOPS}; got {choice!r}")
    if choice == "auto":
        return "in-turn" if jax.default_backend() == "cpu" else "side-by-side"
    return choice


def render(
    model: mjx.Model, data: mjx.Data, cameras: Cameras, variation: RenderVariation
) -> Frames:
    """Renders rgb, depth and segmentation for every camera of one environment.

    Pure and unbatched: batch with `jax.vmap(render, in_axes=(None, 0, None, 0))`
    over datas and variations (or also over a batch of models). Camera poses
    come from `data.cam_xpos` / `data.cam_xmat`, which `mjx.forward` (or
    `mjx.kinematics` followed by `mjx.com_pos` and `mjx.camlight`) fills in;
    after `mjx.kinematics` alone they are stale. The variation's camera offsets
    are applied on top of those poses, its geom position offsets on top of
    `data.geom_xpos` (for this render only; `data` itself is not changed).

    Args:
        model: the MJX model (G = `model.ngeom` geoms).
        data: the MJX data with up-to-date geom and camera poses.
        cameras: the cameras from `make_cameras` (C cameras, H x W pixels).
        variation: colours, textures, light, camera and geom offsets.

    Returns:
        `Frames` with rgb [C, H, W, 3] uint8, depth [C, H, W] float32 (metres
        along the ray, +inf on a miss) and seg [C, H, W] int32 (-1 on a miss).

    Raises:
        ValueError: if a variation field's shape does not match G or C, or the
            cameras do not fit the model.
    """
    num_cams, h, w = cameras.num_cams, cameras.height, cameras.width
    _check_variation(model.ngeom, num_cams, variation)
    variation = jax.tree.map(jnp.asarray, variation)  # numpy leaves can't take traced indices
    if max(cameras.cam_ids) >= model.ncam:
        raise ValueError(f"camera ids {cameras.cam_ids} out of range for a model with {model.ncam}")
    if tuple(cameras.rays_cam.shape) != (num_cams, h, w, 3):
        raise ValueError(
            f"Cameras.rays_cam: expected shape {(num_cams, h, w, 3)}, got {cameras.rays_cam.shape}"
        )
    if model.mat_rgba.shape[0] == 0:
        # MJX's ray cast reads mat_rgba[geom_matid] for every geom, -1 included, which an
        # empty table cannot give: one stand-in row (no geom names it) lets it trace.
        model = model.replace(mat_rgba=jnp.zeros((1, 4), jnp.float32))
    pos, rot = _camera_poses(data, cameras, variation)
    data = data.replace(geom_xpos=data.geom_xpos + variation.geom_pos_offset)  # rendering only
    cam_fn = functools.partial(
        _render_camera, model, data, cameras.geomgroup, cameras.textures, variation
    )
    if camera_loop() == "side-by-side":
        rgb, depth, seg = jax.vmap(cam_fn)(pos, rot, cameras.rays_cam)
    else:
        rgb, depth, seg = jax.lax.map(lambda args: cam_fn(*args), (pos, rot, cameras.rays_cam))
    return Frames(
        rgb=rgb.reshape(num_cams, h, w, 3),
        depth=depth.reshape(num_cams, h, w),
        seg=seg.reshape(num_cams, h, w),
    )
