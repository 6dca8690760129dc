"""Tests for mjxrobust.render: closed-form depth, segmentation, shading, textures."""

import pathlib
import re

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjxrobust import render

SCENE = pathlib.Path(__file__).parent / "assets" / "render_scene.xml"
CAM_NAMES = ("top", "angled", "ball_cam", "crate_cam", "sky", "wrist")
H, W = 21, 29  # odd sizes, so pixel (10, 14) is the exact optical axis
CI, CJ = H // 2, W // 2
GEOMS = ("floor", "ball", "egg", "crate")  # visible geoms, ids 0..3
TEX_S = 0.25  # floor texture period (m)


@pytest.fixture(scope="module")
def scene():
    """Model, compiled pose and render functions shared by every test."""
    mj_model = mujoco.MjModel.from_xml_path(str(SCENE))
    model = mjx.put_model(mj_model)

    @jax.jit
    def pose_fn(qpos):
        data = mjx.make_data(model).replace(qpos=qpos)
        return mjx.camlight(model, mjx.com_pos(model, mjx.kinematics(model, data)))

    cams = render.make_cameras(mj_model, CAM_NAMES, H, W)
    render_fn = jax.jit(render.render)
    return {
        "mj_model": mj_model,
        "model": model,
        "pose_fn": pose_fn,
        "cams": cams,
        "render_fn": render_fn,
        "var": render.default_variation(mj_model, len(CAM_NAMES)),
    }


def _gid(mj_model, name):
    return mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_GEOM, name)


def _cid(name):
    return CAM_NAMES.index(name)


def _qpos(mj_model, crate_x=0.0, rig_z=0.0):
    qpos = np.zeros(mj_model.nq)
    qpos[mj_model.joint("crate_x").qposadr[0]] = crate_x
    qpos[mj_model.joint("rig_z").qposadr[0]] = rig_z
    return qpos


def _frames(scene, variation=None, **qpos_kw):
    data = scene["pose_fn"](jnp.asarray(_qpos(scene["mj_model"], **qpos_kw)))
    frames = scene["render_fn"](scene["model"], data, scene["cams"], variation or scene["var"])
    return jax.tree.map(np.asarray, frames)


def _mj_data(mj_model, **qpos_kw):
    mj_data = mujoco.MjData(mj_model)
    mj_data.qpos[:] = _qpos(mj_model, **qpos_kw)
    mujoco.mj_forward(mj_model, mj_data)
    return mj_data


# ---------------------------------------------------------------- numpy oracle


def _ref_rays(mj_model, mj_data, cam_id):
    """World-frame ray origin [3] and unit directions [H, W, 3], from a focal length.

    Pinhole with f = (H/2) / tan(fovy/2) pixels; pixel centre (i + 0.5, j + 0.5)
    maps to (u, v) = (j + 0.5 - W/2, i + 0.5 - H/2) and the camera-frame ray
    (u, -v, -f): image rows go down while the camera's y axis goes up, and the
    camera looks along -z.
    """
    f = (H / 2) / np.tan(np.deg2rad(mj_model.cam_fovy[cam_id]) / 2)
    u = np.arange(W) + 0.5 - W / 2
    v = np.arange(H) + 0.5 - H / 2
    uu, vv = np.meshgrid(u, v)
    d = np.stack([uu, -vv, -f * np.ones_like(uu)], -1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    xmat = mj_data.cam_xmat[cam_id].reshape(3, 3)
    return mj_data.cam_xpos[cam_id].copy(), d @ xmat.T


def _to_local(mj_data, gid, o, d):
    r = mj_data.geom_xmat[gid].reshape(3, 3)
    return (o - mj_data.geom_xpos[gid]) @ r, d @ r


def _t_plane(o, d):
    """Ray vs the plane z = 0 seen from above."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -o[2] / d[..., 2]
    return np.where((d[..., 2] < 0) & (t >= 0), t, np.inf)


def _t_unit_sphere(o, d):
    """Ray o + t d vs the unit sphere at the origin (d need not be unit)."""
    a = np.sum(d * d, -1)
    b = np.sum(o * d, -1)
    c = np.sum(o * o, -1) - 1.0
    disc = b * b - a * c
    t = (-b - np.sqrt(np.maximum(disc, 0))) / a
    return np.where((disc >= 0) & (t >= 0), t, np.inf)


def _t_box(o, d, half):
    """Slab method: entry distance and entry-face axis of an axis-aligned box."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - o) / d
        t2 = (half - o) / d
    t_near = np.minimum(t1, t2)
    t_in, t_out = t_near.max(-1), np.maximum(t1, t2).min(-1)
    t = np.where((t_in <= t_out) & (t_in >= 0), t_in, np.inf)
    return t, t_near.argmax(-1)


def _oracle(mj_model, mj_data, cam_id):
    """Closed-form depth, seg and world normals for one camera."""
    o, d = _ref_rays(mj_model, mj_data, cam_id)
    ts, normals = [], []
    ts.append(_t_plane(o, d))
    normals.append(np.broadcast_to([0.0, 0.0, 1.0], d.shape))
    for name in ("ball", "egg"):  # sphere and ellipsoid: scale to the unit sphere
        gid = _gid(mj_model, name)
        size = mj_model.geom_size[gid]
        size = np.full(3, size[0]) if name == "ball" else size
        lo, ld = _to_local(mj_data, gid, o, d)
        t = _t_unit_sphere(lo / size, ld / size)
        p = lo + np.where(np.isinf(t), 0, t)[..., None] * ld
        n = p / size**2
        n /= np.linalg.norm(n, axis=-1, keepdims=True) + 1e-12
        ts.append(t)
        normals.append(n @ mj_data.geom_xmat[gid].reshape(3, 3).T)
    gid = _gid(mj_model, "crate")
    lo, ld = _to_local(mj_data, gid, o, d)
    t, axis = _t_box(lo, ld, mj_model.geom_size[gid])
    n = np.eye(3)[axis] * -np.sign(np.take_along_axis(ld, axis[..., None], -1))
    ts.append(t)
    normals.append(n @ mj_data.geom_xmat[gid].reshape(3, 3).T)
    ts = np.stack(ts)
    nearest = ts.argmin(0)
    depth = ts.min(0)
    seg = np.where(np.isinf(depth), -1, nearest)
    normal = np.take_along_axis(np.stack(normals), nearest[None, ..., None], 0)[0]
    return {"o": o, "d": d, "depth": depth, "seg": seg, "normal": normal}


# ---------------------------------------------------------------------- tests


def test_depth_and_seg_match_closed_form(scene):
    mj_model = scene["mj_model"]
    frames = _frames(scene)
    mj_data = _mj_data(mj_model)
    assert [_gid(mj_model, g) for g in GEOMS] == [0, 1, 2, 3]
    seen = set()
    for name in ("top", "angled", "ball_cam", "crate_cam", "wrist"):
        ref = _oracle(mj_model, mj_data, mj_model.camera(name).id)
        seg, depth = frames.seg[_cid(name)], frames.depth[_cid(name)]
        # Grazing rays may flip between float32 and float64; allow 2 pixels.
        assert np.sum(seg != ref["seg"]) <= 2, name
        same = (seg == ref["seg"]) & (seg >= 0)
        np.testing.assert_allclose(depth[same], ref["depth"][same], rtol=1e-5, atol=1e-5)
        seen |= set(np.unique(seg[same]).tolist())
    assert seen == {0, 1, 2, 3}  # every primitive type was checked somewhere


def test_seg_ids_centre_pixels_and_background(scene):
    mj_model, frames, var = scene["mj_model"], _frames(scene), scene["var"]
    ball = _gid(mj_model, "ball")
    # ball_cam hangs 1 m up straight over the ball (top at z = 0.3).
    assert frames.seg[_cid("ball_cam"), CI, CJ] == ball
    np.testing.assert_allclose(frames.depth[_cid("ball_cam"), CI, CJ], 0.7, rtol=1e-5)
    # The crate top (z = 0.2) is 0.4 m below crate_cam.
    assert frames.seg[_cid("crate_cam"), CI, CJ] == _gid(mj_model, "crate")
    np.testing.assert_allclose(frames.depth[_cid("crate_cam"), CI, CJ], 0.4, rtol=1e-5)
    # The sky camera looks straight up, past everything.
    sky = _cid("sky")
    assert np.all(frames.seg[sky] == -1)
    assert np.all(np.isposinf(frames.depth[sky]))
    expected_bg = np.round(np.asarray(var.background_rgb) * 255).astype(np.uint8)
    assert np.all(frames.rgb[sky] == expected_bg)


def test_geomgroup_hides_collision_geoms(scene):
    mj_model, model = scene["mj_model"], scene["model"]
    hidden = _gid(mj_model, "rig_hidden")  # group 3, 1.0 +- 0.05 m up, under "top"
    frames = _frames(scene)
    assert not np.any(frames.seg == hidden)
    np.testing.assert_allclose(frames.depth[_cid("top"), CI, CJ], 1.5, rtol=1e-5)
    cams = render.make_cameras(mj_model, ["top"], H, W, geomgroup=(1, 1, 1, 1, 0, 0))
    data = scene["pose_fn"](jnp.asarray(_qpos(mj_model)))
    shown = jax.jit(render.render)(model, data, cams, render.default_variation(mj_model, 1))
    assert shown.seg[0, CI, CJ] == hidden
    np.testing.assert_allclose(shown.depth[0, CI, CJ], 1.5 - 1.05, rtol=1e-5)


def test_body_camera_moves_with_body(scene):
    mj_model = scene["mj_model"]
    wrist = _cid("wrist")
    before = _frames(scene)
    after = _frames(scene, rig_z=0.25)
    # The wrist camera looks straight down from z = 1 (+ 0.25): the depth to the
    # floor along every ray scales with the height, h / cos(angle).
    np.testing.assert_allclose(before.depth[wrist, CI, CJ], 1.0, rtol=1e-5)
    np.testing.assert_allclose(after.depth[wrist, CI, CJ], 1.25, rtol=1e-5)
    floor = (before.seg[wrist] == 0) & (after.seg[wrist] == 0)
    assert floor.sum() > H * W // 2
    ratio = after.depth[wrist][floor] / before.depth[wrist][floor]
    np.testing.assert_allclose(ratio, 1.25, rtol=1e-5)
    # Objects shrink in the image as the camera rises; fixed cameras don't change.
    assert (after.seg[wrist] > 0).sum() < (before.seg[wrist] > 0).sum()
    np.testing.assert_array_equal(after.depth[_cid("top")], before.depth[_cid("top")])
    # Independent check of the pose against MuJoCo itself.
    ref = _oracle(mj_model, _mj_data(mj_model, rig_z=0.25), mj_model.camera("wrist").id)
    assert np.sum(after.seg[wrist] != ref["seg"]) <= 2


def test_colour_change_touches_only_that_geom(scene):
    mj_model, var = scene["mj_model"], scene["var"]
    ball = _gid(mj_model, "ball")
    before = _frames(scene)
    after = _frames(scene, var.replace(geom_rgb=var.geom_rgb.at[ball].set(jnp.array([0, 1, 0]))))
    changed = np.any(before.rgb != after.rgb, axis=-1)
    np.testing.assert_array_equal(changed, before.seg == ball)
    assert changed.sum() > 20


def _flat_light(var, **kw):
    """Ambient 1, no directional light: the rgb is exactly the albedo."""
    return var.replace(ambient=jnp.ones(3), light_rgb=jnp.zeros(3), **kw)


def _u8(c):
    return np.round(np.asarray(c) * 255).astype(np.uint8)


def _floor_texture(scene, texture, scale, rgb, rgb2):
    var = scene["var"]
    var = _flat_light(
        var,
        geom_texture=var.geom_texture.at[0].set(texture),
        geom_tex_scale=var.geom_tex_scale.at[0].set(scale),
        geom_rgb=var.geom_rgb.at[0].set(jnp.array(rgb)),
        geom_rgb2=var.geom_rgb2.at[0].set(jnp.array(rgb2)),
    )
    return _frames(scene, var)


@pytest.mark.parametrize("texture", [1, 2])
def test_checker_and_stripes_on_floor(scene, texture):
    mj_model = scene["mj_model"]
    rgb, rgb2 = (0.8, 0.2, 0.2), (0.2, 0.2, 0.8)
    frames = _floor_texture(scene, texture, TEX_S, rgb, rgb2)
    top = _cid("top")
    ref = _oracle(mj_model, _mj_data(mj_model), mj_model.camera("top").id)
    hit = ref["o"] + ref["depth"][..., None] * ref["d"]  # floor frame = world frame
    q = hit[..., :2] / TEX_S
    cells = np.floor(q)
    # checker: parity of floor(x/s) + floor(y/s) (+ floor(0) for z); stripes: floor(x/s)
    parity = (cells.sum(-1) if texture == 1 else cells[..., 0]) % 2
    frac = np.abs(q - np.round(q))
    mask = (frames.seg[top] == 0) & (ref["seg"] == 0) & np.all(frac > 1e-3, -1)
    expected = np.where(parity[..., None] == 0, _u8(rgb), _u8(rgb2))
    np.testing.assert_array_equal(frames.rgb[top][mask], expected[mask])
    assert (mask & (parity == 0)).sum() > 20 and (mask & (parity == 1)).sum() > 20


def test_noise_texture_blends_between_colours(scene):
    rgb, rgb2 = (0.9, 0.1, 0.5), (0.1, 0.7, 0.5)
    frames = _floor_texture(scene, 3, 0.3, rgb, rgb2)
    top = _cid("top")
    floor = frames.rgb[top][frames.seg[top] == 0].astype(int)
    lo, hi = np.minimum(_u8(rgb), _u8(rgb2)), np.maximum(_u8(rgb), _u8(rgb2))
    assert np.all((floor >= lo) & (floor <= hi))
    assert len(np.unique(floor[:, 0])) > 30  # a continuum, not two colours
    # The blend is one weight for all channels: the blue channel stays 0.5.
    assert np.all(floor[:, 2] == _u8(0.5))


def test_flat_cameras_draw_flat_colours_and_the_same_untextured_frames(scene):
    """Cameras with textures off draw each hit in its geom's flat colour (the floor's
    checker becomes its first colour, exactly) and, for a variation without textures,
    the very frames of cameras that draw them."""
    data = scene["pose_fn"](jnp.asarray(_qpos(scene["mj_model"])))
    flat_cams = render.make_cameras(scene["mj_model"], CAM_NAMES, H, W, textures=False)
    assert not flat_cams.textures and render.show_textures(flat_cams).textures
    plain = jax.tree.map(
        np.asarray, scene["render_fn"](scene["model"], data, flat_cams, scene["var"])
    )
    want = _frames(scene)
    for got, ref in zip(jax.tree.leaves(plain), jax.tree.leaves(want), strict=True):
        np.testing.assert_array_equal(got, ref)
    rgb, rgb2 = (0.8, 0.2, 0.2), (0.2, 0.2, 0.8)
    textured = _floor_texture(scene, 1, TEX_S, rgb, rgb2)  # drawn by cameras that texture
    var = _flat_light(
        scene["var"],
        geom_texture=scene["var"].geom_texture.at[0].set(1),
        geom_rgb=scene["var"].geom_rgb.at[0].set(jnp.array(rgb)),
        geom_rgb2=scene["var"].geom_rgb2.at[0].set(jnp.array(rgb2)),
    )
    flat = jax.tree.map(np.asarray, scene["render_fn"](scene["model"], data, flat_cams, var))
    top = _cid("top")
    floor = flat.seg[top] == 0
    assert floor.sum() > 40
    np.testing.assert_array_equal(flat.rgb[top][floor], np.broadcast_to(_u8(rgb), (floor.sum(), 3)))
    assert len(np.unique(textured.rgb[top][floor], axis=0)) == 2  # the checker, both colours


def test_value_noise_is_smooth_and_hits_lattice_values():
    key = jax.random.key(0)
    q = jax.random.uniform(key, (256, 3), minval=-5.0, maxval=5.0)
    noise_fn = jax.jit(render.value_noise)
    n = noise_fn(q)
    assert np.all((n >= 0) & (n <= 1))
    assert float(jnp.std(n)) > 0.1
    step = noise_fn(q + 1e-3) - n
    assert float(jnp.max(jnp.abs(step))) < 1e-2  # continuous
    lattice = jnp.floor(q)
    np.testing.assert_allclose(noise_fn(lattice), render._hash3(lattice), atol=1e-6)


def test_texture_moves_with_body(scene):
    mj_model, var = scene["mj_model"], scene["var"]
    crate, s = _gid(mj_model, "crate"), 0.06
    var = _flat_light(
        var,
        geom_texture=var.geom_texture.at[crate].set(1),
        geom_tex_scale=var.geom_tex_scale.at[crate].set(s),
        geom_rgb=var.geom_rgb.at[crate].set(jnp.ones(3)),
        geom_rgb2=var.geom_rgb2.at[crate].set(jnp.zeros(3)),
    )
    cam = _cid("crate_cam")
    for shift in (0.0, 0.03):  # half a texture cell
        frames = _frames(scene, var, crate_x=shift)
        mj_data = _mj_data(mj_model, crate_x=shift)
        o, d = _ref_rays(mj_model, mj_data, mj_model.camera("crate_cam").id)
        p = o + frames.depth[cam][..., None] * d
        local = (p - mj_data.geom_xpos[crate]) @ mj_data.geom_xmat[crate].reshape(3, 3)
        top = (frames.seg[cam] == crate) & (np.abs(local[..., 2] - 0.1) < 1e-4)
        q = local / s
        q[..., 2] = 0.1 / s  # the top face, floor(0.1 / 0.06) = 1
        frac = np.abs(q - np.round(q))[..., :2]
        mask = top & np.all(frac > 2e-3, -1)
        parity = np.floor(q).sum(-1) % 2
        white = frames.rgb[cam][..., 0] == 255
        np.testing.assert_array_equal(white[mask], parity[mask] == 0)
        world_parity = (np.floor(p / s).sum(-1)) % 2
        assert np.mean(white[mask] != (world_parity[mask] == 0)) > 0.2
        assert mask.sum() > 50


def test_shading_matches_analytic_normals(scene):
    mj_model, var = scene["mj_model"], scene["var"]
    frames = _frames(scene)
    mj_data = _mj_data(mj_model)
    light = np.asarray(var.light_dir) / np.linalg.norm(var.light_dir)
    albedo = np.asarray(var.geom_rgb)
    for name in ("top", "angled", "crate_cam"):
        ref = _oracle(mj_model, mj_data, mj_model.camera(name).id)
        seg = frames.seg[_cid(name)]
        ok = (seg == ref["seg"]) & (seg >= 0)
        lambert = np.maximum(ref["normal"] @ -light, 0)[..., None]
        shade = np.asarray(var.ambient) + np.asarray(var.light_rgb) * lambert
        expected = np.clip(albedo[np.maximum(ref["seg"], 0)] * shade, 0, 1) * 255
        err = np.abs(frames.rgb[_cid(name)].astype(float) - expected)[ok]
        # Box edges are ambiguous between two faces: allow 2 pixels off.
        assert np.sum(np.any(err > 1.0, -1)) <= 2, name


def test_sphere_lit_from_camera_is_brightest_at_centre(scene):
    mj_model, var = scene["mj_model"], scene["var"]
    ball = _gid(mj_model, "ball")
    var = var.replace(
        light_dir=jnp.array([0.0, 0.0, -1.0]),  # travels down, along ball_cam's view
        light_rgb=jnp.full(3, 0.6),
        ambient=jnp.full(3, 0.1),
        geom_rgb=var.geom_rgb.at[ball].set(jnp.array([0.5, 0.0, 0.0])),
    )
    frames = _frames(scene, var)
    cam = _cid("ball_cam")
    red = frames.rgb[cam][..., 0].astype(int)
    on_ball = frames.seg[cam] == ball
    assert red[CI, CJ] == round(0.5 * (0.1 + 0.6) * 255)  # n . -l = 1 at the pole
    assert red[CI, CJ] == red[on_ball].max()
    ii, jj = np.nonzero(on_ball)
    radius = np.hypot(ii - CI, jj - CJ)
    assert np.corrcoef(radius, red[on_ball])[0, 1] < -0.9
    assert red[on_ball].min() < red[CI, CJ] - 30


def test_plane_facing_light_and_two_sided_normals(scene):
    mj_model, var = scene["mj_model"], scene["var"]
    ball = _gid(mj_model, "ball")
    var = var.replace(
        light_dir=jnp.array([0.0, 0.0, -2.0]),  # normalised inside render
        light_rgb=jnp.full(3, 0.5),
        ambient=jnp.full(3, 0.25),
    )
    # Put ball_cam inside the ball (z = 1 - 0.75 = 0.25, centre 0.2, radius 0.1).
    offset = var.cam_pos_offset.at[_cid("ball_cam")].set(jnp.array([0.0, 0.0, -0.75]))
    frames = _frames(scene, var.replace(cam_pos_offset=offset))
    top = _cid("top")
    # The floor (albedo 0.8 from its material) faces the light: 0.8 * (0.25 + 0.5).
    assert np.all(frames.rgb[top][frames.seg[top] == 0] == round(0.8 * 0.75 * 255))
    # From inside, the ray hits the ball's bottom at z = 0.1, whose outward normal
    # points away from the camera and the light; two-sided shading flips it.
    cam = _cid("ball_cam")
    assert frames.seg[cam, CI, CJ] == ball
    np.testing.assert_allclose(frames.depth[cam, CI, CJ], 0.15, rtol=1e-4)
    assert frames.rgb[cam, CI, CJ, 0] == round(1.0 * 0.75 * 255)


def test_local_normal_per_type():
    g = mujoco.mjtGeom
    cases = [  # (type, size, local point, expected normal)
        (g.mjGEOM_PLANE, (1, 1, 0.1), (0.3, -0.2, 0.0), (0, 0, 1)),
        (g.mjGEOM_SPHERE, (0.5, 0, 0), (0.3, 0.0, -0.4), (0.6, 0, -0.8)),
        (g.mjGEOM_CAPSULE, (0.1, 0.3, 0), (0.0, 0.1, 0.2), (0, 1, 0)),  # side
        (g.mjGEOM_CAPSULE, (0.1, 0.3, 0), (0.06, 0.0, 0.38), (0.6, 0, 0.8)),  # cap
        (g.mjGEOM_ELLIPSOID, (2, 1, 1), (2.0, 0.0, 0.0), (1, 0, 0)),
        (g.mjGEOM_ELLIPSOID, (1, 2, 1), (0.6, 0.0, 0.8), (0.6, 0, 0.8)),
        (g.mjGEOM_ELLIPSOID, (2, 1, 1), (np.sqrt(2), np.sqrt(0.5), 0), (1, 2, 0)),
        (g.mjGEOM_BOX, (0.1, 0.2, 0.3), (0.05, -0.2, 0.1), (0, -1, 0)),
        (g.mjGEOM_BOX, (0.1, 0.2, 0.3), (0.1, 0.19, -0.29), (1, 0, 0)),
        (g.mjGEOM_CAPSULE, (0.1, 0.3, 0), (0.0, 0.0, -0.4), (0, 0, -1)),  # bottom pole
        (g.mjGEOM_CYLINDER, (0.1, 0.3, 0), (0.0, -0.1, 0.1), (0, 0.6, -0.8)),  # fallback
        (g.mjGEOM_MESH, (0, 0, 0), (1.0, 2.0, 3.0), (0, 0.6, -0.8)),  # fallback
    ]
    gtype = jnp.array([int(c[0]) for c in cases])
    size = jnp.array([c[1] for c in cases], jnp.float32)
    p = jnp.array([c[2] for c in cases], jnp.float32)
    fallback = jnp.broadcast_to(jnp.array([0.0, 0.6, -0.8]), p.shape)
    expected = np.array([c[3] for c in cases], np.float64)
    expected /= np.linalg.norm(expected, axis=-1, keepdims=True)
    got = render.local_normal(gtype, size, p, fallback)
    np.testing.assert_allclose(got, expected, atol=1e-5)


def test_pos_offset_moves_camera_along_its_own_axis(scene):
    var, d = scene["var"], 0.4
    offset = var.cam_pos_offset.at[:, 2].set(-d)  # every camera forward by d
    base, moved = _frames(scene), _frames(scene, var.replace(cam_pos_offset=offset))
    for name, centre in (("top", 1.5), ("angled", 2.0), ("wrist", 1.0)):
        c = _cid(name)
        np.testing.assert_allclose(base.depth[c, CI, CJ], centre, rtol=1e-5)
        np.testing.assert_allclose(moved.depth[c, CI, CJ], centre - d, rtol=1e-5)


def test_rot_offset_turns_the_view(scene):
    mj_model, var = scene["mj_model"], scene["var"]
    top = _cid("top")
    # From (0, 0, 1.5) the ball centre (0.3, 0, 0.2) is along (0.3, 0, -1.3).
    # R_y(a) maps the view axis (0, 0, -1) to (-sin a, 0, -cos a), so a = -atan(0.3/1.3).
    rot = var.cam_rot_offset.at[top].set(jnp.array([0.0, -np.arctan2(0.3, 1.3), 0.0]))
    frames = _frames(scene, var.replace(cam_rot_offset=rot))
    assert frames.seg[top, CI, CJ] == _gid(mj_model, "ball")
    np.testing.assert_allclose(frames.depth[top, CI, CJ], np.hypot(0.3, 1.3) - 0.1, rtol=1e-5)
    # Rolling pi about the optical axis turns the image upside down.
    roll = var.cam_rot_offset.at[:, 2].set(np.pi)
    base, rolled = _frames(scene), _frames(scene, var.replace(cam_rot_offset=roll))
    for name in ("top", "angled", "wrist"):
        c = _cid(name)
        assert np.sum(rolled.seg[c] != base.seg[c][::-1, ::-1]) <= 2, name
        assert np.any(base.seg[c] != base.seg[c][::-1, ::-1])  # not symmetric already


def _put_data(mj_model, **qpos_kw):
    return mjx.put_data(mj_model, _mj_data(mj_model, **qpos_kw))


def test_geom_pos_offset_equals_moving_the_geom_in_the_model(scene):
    # Oracle: the same scene with the ball's geom_pos moved in the MuJoCo model itself,
    # ball checkered so that its texture must move with it too.
    mj_model, cams, var = scene["mj_model"], scene["cams"], scene["var"]
    ball, offset = _gid(mj_model, "ball"), np.array([-0.12, 0.05, 0.03])
    var = var.replace(
        geom_texture=var.geom_texture.at[ball].set(1),
        geom_tex_scale=var.geom_tex_scale.at[ball].set(0.05),
    )
    moved_model = mujoco.MjModel.from_xml_path(str(SCENE))
    moved_model.geom_pos[ball] += offset
    want = scene["render_fn"](mjx.put_model(moved_model), _put_data(moved_model), cams, var)
    shifted = var.replace(geom_pos_offset=var.geom_pos_offset.at[ball].set(offset))
    got = scene["render_fn"](scene["model"], _put_data(mj_model), cams, shifted)
    want, got = jax.tree.map(np.asarray, (want, got))
    np.testing.assert_array_equal(got.seg, want.seg)
    np.testing.assert_allclose(got.depth, want.depth, rtol=1e-5)
    assert np.max(np.abs(got.rgb.astype(int) - want.rgb)) <= 1
    base = _frames(scene, var)
    assert np.sum(got.seg != base.seg) > 20  # the ball did move


def test_geom_pos_offset_moves_the_silhouette_as_projected(scene):
    mj_model, var = scene["mj_model"], scene["var"]
    ball, cam = _gid(mj_model, "ball"), _cid("ball_cam")
    base = _frames(scene)
    # Onto the top camera's axis: the centre ray meets the ball's top, 1.5 - 0.3 m away.
    to_axis = var.geom_pos_offset.at[ball].set(jnp.array([-0.3, 0.0, 0.0]))
    on_axis = _frames(scene, var.replace(geom_pos_offset=to_axis))
    assert on_axis.seg[_cid("top"), CI, CJ] == ball
    np.testing.assert_allclose(on_axis.depth[_cid("top"), CI, CJ], 1.2, rtol=1e-5)
    # ball_cam looks straight down at the ball (centre 0.8 m ahead, r = 0.1 m). Moved by
    # dx along +x the ball's centre is seen at angle t = atan(dx / 0.8) off the axis and
    # its outline spans t -+ a, sin a = r / |(dx, 0.8)|: the silhouette, an ellipse,
    # is centred at f (tan(t + a) + tan(t - a)) / 2 = f sin 2t / (cos 2t + cos 2a)
    # pixels right of the image centre, f = (H / 2) / tan(10 deg) = 59.5 px.
    f, z, r = (H / 2) / np.tan(np.deg2rad(10.0)), 0.8, 0.1
    dx = 3.0 * z / f  # about 3 px
    t, a = np.arctan2(dx, z), np.arcsin(r / np.hypot(dx, z))
    expected = f * np.sin(2 * t) / (np.cos(2 * t) + np.cos(2 * a))
    moved = _frames(scene, var.replace(geom_pos_offset=var.geom_pos_offset.at[ball, 0].set(dx)))
    rows, cols = np.nonzero(base.seg[cam] == ball)
    rows2, cols2 = np.nonzero(moved.seg[cam] == ball)
    assert rows.size > 100 and abs(rows2.size - rows.size) <= 6
    np.testing.assert_allclose(cols.mean(), CJ, atol=1e-6)  # centred before
    np.testing.assert_allclose(cols2.mean() - cols.mean(), expected, atol=0.1)
    np.testing.assert_allclose(rows2.mean(), rows.mean(), atol=1e-6)  # no vertical motion


def test_geom_pos_offset_below_the_floor_hides_the_geom(scene):
    mj_model, var = scene["mj_model"], scene["var"]
    ball = _gid(mj_model, "ball")
    base = _frames(scene)
    sunk = _frames(scene, var.replace(geom_pos_offset=var.geom_pos_offset.at[ball, 2].set(-1.0)))
    assert (base.seg == ball).sum() > 20 and not (sunk.seg == ball).any()
    # Elsewhere nothing changes; where the ball was, the floor (or what it hid) shows.
    keep = base.seg != ball
    np.testing.assert_array_equal(sunk.rgb[keep], base.rgb[keep])
    assert np.all(sunk.seg[~keep] >= 0)


def test_rotvec_to_mat_matches_mujoco():
    for rotvec in ([0.0, 0.0, 0.0], [0.3, -0.2, 1.1], [1e-6, 0.0, 0.0], [0.0, np.pi, 0.0]):
        rotvec = np.array(rotvec)
        angle = np.linalg.norm(rotvec)
        quat = np.zeros(4)
        axis = rotvec / angle if angle > 0 else np.array([1.0, 0, 0])
        mujoco.mju_axisAngle2Quat(quat, axis, angle)
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, quat)
        got = render.rotvec_to_mat(jnp.asarray(rotvec, jnp.float32))
        np.testing.assert_allclose(got, mat.reshape(3, 3), atol=1e-6)


def test_vmap_jit_equals_single_renders(scene):
    mj_model, model, cams, var = scene["mj_model"], scene["model"], scene["cams"], scene["var"]
    ball = _gid(mj_model, "ball")
    poses = [
        dict(crate_x=0.0, rig_z=0.0),
        dict(crate_x=0.05, rig_z=0.2),
        dict(crate_x=-0.1, rig_z=-0.3),
    ]
    datas = [scene["pose_fn"](jnp.asarray(_qpos(mj_model, **p))) for p in poses]
    variations = [
        var.replace(
            geom_rgb=var.geom_rgb.at[ball].set(jnp.array([k / 3, 0.5, 1 - k / 3])),
            cam_pos_offset=var.cam_pos_offset.at[0, 0].set(0.1 * k),
        )
        for k in range(3)
    ]
    stack = lambda xs: jax.tree.map(lambda *a: jnp.stack(a), *xs)  # noqa: E731
    batched_fn = jax.jit(jax.vmap(render.render, in_axes=(None, 0, None, 0)))
    batch = jax.tree.map(np.asarray, batched_fn(model, stack(datas), cams, stack(variations)))
    assert batch.rgb.shape == (3, len(CAM_NAMES), H, W, 3) and batch.rgb.dtype == np.uint8
    assert batch.depth.dtype == np.float32 and batch.seg.dtype == np.int32
    for k in range(3):
        single = jax.tree.map(np.asarray, scene["render_fn"](model, datas[k], cams, variations[k]))
        np.testing.assert_array_equal(batch.seg[k], single.seg)
        # The batched and the single program fuse the ray maths differently: a few float32
        # depths differ by ~2e-6 relative (seen once in 3,654), a handful of ulps.
        np.testing.assert_allclose(batch.depth[k], single.depth, rtol=1e-5)
        assert np.max(np.abs(batch.rgb[k].astype(int) - single.rgb)) <= 1
    assert np.any(batch.rgb[0] != batch.rgb[1]) and np.any(batch.seg[1] != batch.seg[2])


def test_cameras_render_one_after_another_in_the_scratch_of_one(scene):
    """Six cameras need about the scratch of one: the renderer runs them in turn, not side
    by side (under ``vmap`` six would hold six times the per-geom ray intermediates)."""
    mj_model, model = scene["mj_model"], scene["model"]
    data = scene["pose_fn"](jnp.asarray(_qpos(mj_model)))
    datas = jax.tree.map(lambda x: jnp.stack([x] * 8), data)

    def scratch(names):
        cams = render.make_cameras(mj_model, names, H, W)
        var = render.default_variation(mj_model, len(names))
        variations = jax.tree.map(lambda x: jnp.stack([x] * 8), var)
        fn = jax.jit(jax.vmap(render.render, in_axes=(None, 0, None, 0)))
        compiled = fn.lower(model, datas, cams, variations).compile()
        return compiled.memory_analysis().temp_size_in_bytes

    one, six = scratch(CAM_NAMES[:1]), scratch(CAM_NAMES)
    assert one > 0 and six < 1.5 * one, (one, six)


def test_cameras_side_by_side_render_the_frames_drawn_in_turn(scene, monkeypatch):
    """The two camera loops (``render.camera_loop``) are one function: vmap over the
    cameras (accelerators' default) against lax.map (the CPU's)."""
    mj_model, model = scene["mj_model"], scene["model"]
    data = scene["pose_fn"](jnp.asarray(_qpos(mj_model)))
    cams = scene["cams"]
    assert render.camera_loop() == "in-turn"  # the CPU's default
    frames = {}
    for loop in ("in-turn", "side-by-side"):
        monkeypatch.setenv("MJXROBUST_CAMERA_LOOP", loop)
        fn = jax.jit(render.render)  # a fresh jit: the loop is read when it traces
        frames[loop] = jax.tree.map(np.asarray, fn(model, data, cams, scene["var"]))
    a, b = frames["in-turn"], frames["side-by-side"]
    np.testing.assert_array_equal(a.seg, b.seg)
    np.testing.assert_allclose(a.depth, b.depth, rtol=1e-5)
    assert np.max(np.abs(a.rgb.astype(int) - b.rgb)) <= 1
    monkeypatch.setenv("MJXROBUST_CAMERA_LOOP", "sideways")
    with pytest.raises(ValueError, match="MJXROBUST_CAMERA_LOOP"):
        render.camera_loop()


def test_default_variation_uses_material_colour(scene):
    mj_model, var = scene["mj_model"], scene["var"]
    np.testing.assert_allclose(var.geom_rgb[0], [0.8, 0.8, 0.8])  # floor material
    np.testing.assert_allclose(var.geom_rgb[1], [1.0, 0.0, 0.0])  # ball rgba
    assert var.geom_rgb.shape == (mj_model.ngeom, 3)
    assert var.cam_pos_offset.shape == (len(CAM_NAMES), 3)
    assert var.geom_pos_offset.shape == (mj_model.ngeom, 3)
    assert not np.any(np.asarray(var.geom_pos_offset))
    assert np.all(np.asarray(var.geom_texture) == 0)


def test_camera_rays_are_unit_and_centred(scene):
    rays = np.asarray(scene["cams"].rays_cam)
    assert rays.shape == (len(CAM_NAMES), H, W, 3)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=-1), 1.0, atol=1e-6)
    np.testing.assert_allclose(rays[:, CI, CJ], np.broadcast_to([0, 0, -1], (6, 3)), atol=1e-7)
    assert scene["cams"].names == CAM_NAMES


def test_bad_camera_name_lists_available(scene):
    with pytest.raises(ValueError, match=r"'nope'.*available.*'top'.*'wrist'"):
        render.make_cameras(scene["mj_model"], ["top", "nope"], H, W)


@pytest.mark.parametrize(
    "kwargs", [dict(height=0, width=8), dict(height=8, width=-1), dict(geomgroup=(1, 1))]
)
def test_bad_camera_sizes_raise(scene, kwargs):
    kwargs = dict(height=8, width=8) | kwargs
    with pytest.raises(ValueError):
        render.make_cameras(scene["mj_model"], ["top"], **kwargs)


@pytest.mark.parametrize(
    "field,shape",
    [
        ("geom_rgb", (4, 3)),
        ("geom_texture", (5, 1)),
        ("cam_pos_offset", (2, 3)),
        ("geom_pos_offset", (3, 3)),
    ],
)
def test_mismatched_variation_raises(scene, field, shape):
    var = scene["var"].replace(**{field: jnp.zeros(shape)})
    data = scene["pose_fn"](jnp.asarray(_qpos(scene["mj_model"])))
    with pytest.raises(
        ValueError, match=rf"{field}: expected shape .* got {re.escape(str(shape))}"
    ):
        render.render(scene["model"], data, scene["cams"], var)


_SMALL = """
<mujoco>
  <asset><material name="m"/></asset>
  <worldbody>
    <geom type="plane" size="1 1 0.1" material="m"/>
    <geom type="cylinder" size="0.1 0.2" pos="0 0 0.3"/>
    <geom type="cylinder" size="0.1 0.2" pos="0 0 0.3" group="3"/>
    <camera name="ortho" projection="orthographic" fovy="2"/>
    <camera name="persp"/>
  </worldbody>
</mujoco>
"""


def test_orthographic_and_cylinder_handling():
    mj_model = mujoco.MjModel.from_xml_string(_SMALL)
    with pytest.raises(ValueError, match="perspective"):
        render.make_cameras(mj_model, ["ortho"], 8, 8)
    with pytest.warns(UserWarning, match=r"geoms \[1\] are of type cylinder"):
        render.make_cameras(mj_model, ["persp"], 8, 8)


def test_a_model_without_materials_renders():
    """A model with no material at all renders (MJX's ray cast indexes an empty
    ``mat_rgba`` with ``geom_matid`` -1 otherwise and fails to trace); the sphere in
    front of the camera is hit at its near surface."""
    xml = """<mujoco><worldbody>
      <camera name="c" pos="0 -1 0.1" xyaxes="1 0 0 0 0 1"/>
      <body pos="0 0 0.1"><freejoint/><geom type="sphere" size="0.05" rgba="1 0 0 1"/></body>
    </worldbody></mujoco>"""
    mj_model = mujoco.MjModel.from_xml_string(xml)
    assert mj_model.nmat == 0
    model = mjx.put_model(mj_model)
    data = mjx.kinematics(model, mjx.make_data(model))
    data = mjx.camlight(model, data)
    cams = render.make_cameras(mj_model, ["c"], 5, 5)
    frames = jax.jit(render.render)(model, data, cams, render.default_variation(mj_model, 1))
    assert int(frames.seg[0, 2, 2]) == 0
    np.testing.assert_allclose(float(frames.depth[0, 2, 2]), 0.95, atol=1e-4)
