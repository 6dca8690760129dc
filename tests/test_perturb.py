"""Perturbations: reliability-mask semantics, and every variation factor touching only its pixels."""

from __future__ import annotations

import itertools

import jax
import jax.extend
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs import registry
from envs.pusht import env as pusht_env
from lab import suites
from mjxrobust import perturb
from mjxrobust import render as render_lib
from mjxrobust.render import rotvec_to_mat

# -- reliability masks ------------------------------------------------------------------


def _images(key, num_cams=3, side=16):
    return jax.random.randint(key, (num_cams, side, side, 3), 0, 256).astype(jnp.uint8)


def test_full_reliability_leaves_images_unchanged_and_zero_drops_them():
    rgb = _images(jax.random.key(0))
    same = perturb.apply_reliability(rgb, jnp.ones(3), jax.random.key(1))
    np.testing.assert_array_equal(same, rgb)  # sigma(1) = 0: bit-for-bit
    dropped = perturb.apply_reliability(rgb, jnp.zeros(3), jax.random.key(1))
    assert dropped.dtype == jnp.uint8 and not np.any(np.asarray(dropped))
    # Per camera: camera 1 dropped, camera 0 untouched, camera 2 noisy.
    mixed = np.asarray(
        perturb.apply_reliability(rgb, jnp.array([1.0, 0.0, 0.5]), jax.random.key(1))
    )
    np.testing.assert_array_equal(mixed[0], rgb[0])
    assert not mixed[1].any()
    assert np.mean(mixed[2] != np.asarray(rgb[2])) > 0.9


def test_noise_std_grows_as_reliability_falls():
    # Mid-grey images: no clipping for small sigma, so the measured std is sigma itself.
    levels = jnp.array([0.95, 0.8, 0.6, 0.4, 0.2, 0.05])
    rgb = jnp.full((levels.size, 64, 64, 3), 128, jnp.uint8)
    out = np.asarray(perturb.apply_reliability(rgb, levels, jax.random.key(2)), np.float64)
    measured = out.reshape(levels.size, -1).std(axis=1)
    assert np.all(np.diff(measured) > 0), measured  # monotone in 1 - M
    expected = 255 * perturb.DEFAULT_NOISE_SCALE * (1 - np.asarray(levels))
    # sigma = 0.5 * 255 * (1 - M): 6.4 and 25.5 grey levels for M = 0.95, 0.8 (12288
    # samples each: the std's standard error is under 1 %; rounding adds 1/12 variance).
    np.testing.assert_allclose(measured[:2], expected[:2], rtol=0.03)
    np.testing.assert_allclose(perturb.noise_std(levels, 0.5), 0.5 * (1 - levels), rtol=1e-6)


def test_mask_noise_is_keyed_and_jit_matches_eager():
    rgb, mask = _images(jax.random.key(3)), jnp.array([0.3, 0.7, 1.0])
    a = perturb.apply_reliability(rgb, mask, jax.random.key(4))
    b = jax.jit(perturb.apply_reliability)(rgb, mask, jax.random.key(4))
    c = perturb.apply_reliability(rgb, mask, jax.random.key(5))
    np.testing.assert_array_equal(a, b)
    assert np.any(np.asarray(a) != np.asarray(c))


def test_perturb_observation_changes_only_rgb_and_draws_per_step():
    obs = {"rgb": _images(jax.random.key(6), 2), "proprio": jnp.arange(2.0)}
    faults = perturb.CameraFaults(
        mask=jnp.array([0.5, 1.0]),
        noise_scale=jnp.float32(0.5),
        key=jax.random.key(7),
        step=jnp.int32(0),
    )
    first = perturb.perturb_observation(obs, faults)
    later = perturb.perturb_observation(obs, faults.replace(step=jnp.int32(1)))
    np.testing.assert_array_equal(first["proprio"], obs["proprio"])
    np.testing.assert_array_equal(first["rgb"][1], obs["rgb"][1])
    assert np.any(np.asarray(first["rgb"][0]) != np.asarray(later["rgb"][0]))


def test_bad_mask_inputs_are_rejected():
    rgb = _images(jax.random.key(8), 2)
    with pytest.raises(ValueError, match="one M per camera"):
        perturb.apply_reliability(rgb, jnp.ones(3), jax.random.key(0))
    with pytest.raises(ValueError, match="uint8"):
        perturb.apply_reliability(rgb.astype(jnp.float32), jnp.ones(2), jax.random.key(0))
    with pytest.raises(ValueError, match="'rgb'"):
        perturb.perturb_observation({"proprio": jnp.zeros(2)}, None)


# -- variation factors on a tiny Push-T frame -------------------------------------------


@pytest.fixture(scope="module")
def scene():
    """A 24 px Push-T env, one jitted render of a fixed state (block seen by both cameras,
    the tool camera also seeing past the table's edge) and its nominal frames."""
    env = registry.make("pusht", height=24, width=24)
    qpos = env.qpos_from(jnp.array([0.0, 0.15, 0.3]), jnp.array([0.0, 0.2]))
    render = jax.jit(lambda variation: env.render_qpos(qpos, variation))
    base = env.default_variation(jax.random.key(0))
    frames = jax.tree.map(np.asarray, render(base))
    return env, render, base, frames


def _roles(env):
    return {r: suites.geom_ids(env, "pusht", r) for r in ("object", "table")}


def _changed(render, base, frames, factor, key=3):
    variation = factor.sample(jax.random.key(key), base)
    new = jax.tree.map(np.asarray, render(variation))
    return np.any(new.rgb != frames.rgb, axis=-1), new  # [C, H, W]


# factor builder, the pixels it may change (from the nominal segmentation), and the
# fraction of those it must change at least.
COLOUR_FACTORS = {
    "object colour (Colosseum palette)": (
        lambda env, r: perturb.PaletteColour(r["object"]),
        "object",
        0.9,
    ),
    "moderate object colour": (
        lambda env, r: perturb.FixedColour(r["object"], suites.MODERATE_OBJECT_RGB),
        "object",
        0.9,
    ),
    "drastic object colour": (
        lambda env, r: perturb.FixedColour(r["object"], suites.DRASTIC_OBJECT_RGB),
        "object",
        0.9,
    ),
    "table colour": (lambda env, r: perturb.UniformColour(r["table"]), "table", 0.9),
    "table texture": (lambda env, r: perturb.ProceduralTexture(r["table"]), "table", 0.3),
    "background texture": (lambda env, r: perturb.BackgroundTexture(), "miss", 0.9),
    "light colour": (lambda env, r: perturb.LightColour(), "hit", 0.5),
    "object x table colour": (
        lambda env, r: perturb.Compose(
            (perturb.PaletteColour(r["object"]), perturb.UniformColour(r["table"]))
        ),
        "object+table",
        0.9,
    ),
}


def _intended(seg, role, roles):
    if role == "miss":
        return seg == -1
    if role == "hit":
        return seg >= 0
    ids = sum((roles[r] for r in role.split("+")), ())
    return np.isin(seg, ids)


@pytest.mark.parametrize("name", sorted(COLOUR_FACTORS))
def test_appearance_factor_changes_only_its_geoms(scene, name):
    env, render, base, frames = scene
    build, role, min_fraction = COLOUR_FACTORS[name]
    roles = _roles(env)
    changed, new = _changed(render, base, frames, build(env, roles))
    np.testing.assert_array_equal(new.seg, frames.seg)  # appearance only, same geometry
    intended = _intended(frames.seg, role, roles)
    assert intended.sum() > 10, f"the test frame shows too few {role} pixels"
    outside = changed & ~intended
    assert not outside.any(), f"{name} changed {outside.sum()} pixels outside {role}"
    assert changed[intended].mean() >= min_fraction, changed[intended].mean()


CAMERA_FACTORS = {
    "Colosseum camera pose (scene)": (lambda env: perturb.CameraPose((0,)), 0),
    "scene camera lowered 9 cm": (lambda env: _ood(env, "scene-camera-lowered"), 0),
    "tool camera 10 cm closer": (lambda env: _ood(env, "tool-camera-closer"), 1),
    "tool camera rotated 5 deg": (lambda env: _ood(env, "tool-camera-rotated"), 1),
}


def _ood(env, name):
    (cond,) = suites.make_suite("pusht-ood", env).select([name]).conditions
    return perturb.Compose(cond.factors)


@pytest.mark.parametrize("name", sorted(CAMERA_FACTORS))
def test_camera_factor_moves_only_its_camera(scene, name):
    env, render, base, frames = scene
    build, cam = CAMERA_FACTORS[name]
    assert env.camera_names[cam] in name
    changed, new = _changed(render, base, frames, build(env))
    others = [c for c in range(len(env.camera_names)) if c != cam]
    np.testing.assert_array_equal(new.rgb[others], frames.rgb[others])
    assert changed[cam].sum() > 5  # the view moved: pixels and geoms under them change
    assert np.any(new.seg[cam] != frames.seg[cam])


def test_nominal_changes_nothing_and_distractors_need_spare_geoms(scene):
    env, render, base, frames = scene
    changed, _ = _changed(render, base, frames, perturb.Nominal())
    assert not changed.any()
    with pytest.raises(ValueError, match="spare distractor geoms"):
        perturb.Distractors(())
    spares = suites.geom_ids(env, "pusht", "distractors")
    with pytest.raises(ValueError, match=r"parked must be \[3, 3\]"):
        perturb.Distractors(spares, parked=((0.0, 0.0, 0.0),), rest_height=(0.0,))
    with pytest.raises(ValueError, match="region"):
        perturb.Distractors(spares, parked=((0.0,) * 3,) * 3, rest_height=(0.0,) * 3)


def test_distractor_recolours_spare_geoms_only(scene):
    # With a spare geom (here the goal marks stand in for one), only its pixels change.
    env, render, base, frames = scene
    goal = tuple(
        mujoco.mj_name2id(env.mj_model, mujoco.mjtObj.mjOBJ_GEOM, n)
        for n in ("goal_bar", "goal_stem")
    )
    changed, _ = _changed(render, base, frames, perturb.Distractors(goal), key=5)
    assert changed.any() and not (changed & ~np.isin(frames.seg, goal)).any()


# -- Push-T's distractor objects ----------------------------------------------------------


def _without_distractors():
    """Push-T's MJCF with the distractor body deleted: the model as it was before it."""
    spec = mujoco.MjSpec.from_file(str(pusht_env.XML_PATH))
    spec.delete(spec.body("distractors"))
    return spec.compile()


def _distractor_factor(env):
    (cond,) = suites.make_suite("pusht-colosseum", env).select(["distractors"]).conditions
    (factor,) = cond.factors
    return factor


def test_parked_distractors_leave_nominal_frames_pixel_identical(scene):
    # Oracle: the same state rendered by the scene without the distractor body.
    env, _, _, frames = scene
    old = _without_distractors()
    assert env.mj_model.ngeom == old.ngeom + 3
    spares = suites.geom_ids(env, "pusht", "distractors")
    assert spares == tuple(range(old.ngeom, old.ngeom + 3))  # appended: other ids unchanged
    model = mjx.put_model(old)
    cams = render_lib.make_cameras(old, pusht_env.CAMERA_NAMES, 24, 24)
    qpos = env.qpos_from(jnp.array([0.0, 0.15, 0.3]), jnp.array([0.0, 0.2]))

    @jax.jit
    def render_old(qpos):
        data = mjx.camlight(model, mjx.kinematics(model, mjx.make_data(model).replace(qpos=qpos)))
        return render_lib.render(model, data, cams, render_lib.default_variation(old, 2))

    want = jax.tree.map(np.asarray, render_old(qpos))
    np.testing.assert_array_equal(frames.rgb, want.rgb)
    np.testing.assert_array_equal(frames.seg, want.seg)
    np.testing.assert_array_equal(frames.depth, want.depth)
    assert not np.isin(frames.seg, spares).any()


@pytest.fixture(scope="module")
def shown_scene(scene):
    """The scene's env as the pusht-colosseum suite evaluates it (``suites.env_for``:
    cameras that also see the spare geoms) and the same state's jitted render."""
    env = suites.env_for(suites.make_suite("pusht-colosseum", scene[0]), scene[0])
    qpos = env.qpos_from(jnp.array([0.0, 0.15, 0.3]), jnp.array([0.0, 0.2]))
    return env, jax.jit(lambda variation: env.render_qpos(qpos, variation))


@pytest.mark.parametrize("task", ["pusht", "close_box"])
def test_spare_geoms_are_hidden_unless_a_suite_shows_them(task):
    env = registry.make(task, height=8, width=8)
    spares = suites.geom_ids(env, task, "distractors")
    assert set(env.mj_model.geom_group[list(spares)]) == {render_lib.SPARE_GROUP}
    assert env.cameras.geomgroup[render_lib.SPARE_GROUP] == 0  # nominal rays skip them
    suite = suites.make_suite("pusht-colosseum" if task == "pusht" else "colosseum-variations", env)
    shown = suites.env_for(suite, env)
    assert shown is not env and env.cameras.geomgroup[render_lib.SPARE_GROUP] == 0
    assert shown.cameras.geomgroup[render_lib.SPARE_GROUP] == 1
    assert shown.cameras.geomgroup[:3] == env.cameras.geomgroup[:3]
    with pytest.raises(ValueError, match=r"group\(s\) \[4\].*env_for"):
        suites.check_env_shows(suite, env)
    suites.check_env_shows(suite, shown)
    # A suite that places no spare geoms evaluates on the env as it is.
    plain = suite.select(["no-variation"])
    assert suites.env_for(plain, env) is env
    suites.check_env_shows(plain, env)


def test_textures_are_drawn_flat_unless_a_suite_textures_geoms():
    env = registry.make("pusht", height=8, width=8)
    assert not env.cameras.textures  # nominal renders skip the texture maths
    table = suites.geom_ids(env, "pusht", "table")
    textured = [suites.Condition("t", "T", (perturb.ProceduralTexture(table),))]
    nested = [
        suites.Condition(
            "n", "N", (perturb.Compose((perturb.Nominal(), perturb.ProceduralTexture(table))),)
        )
    ]
    colour = [suites.Condition("c", "C", (perturb.FixedColour(table, (1.0, 0.0, 0.0)),))]
    for conditions in (textured, nested):
        shown = suites.env_for(conditions, env)
        assert shown.cameras.textures and not env.cameras.textures
        assert shown.cameras.geomgroup == env.cameras.geomgroup  # no spares placed
        with pytest.raises(ValueError, match="draw flat.*env_for"):
            suites.check_env_shows(suites.Suite("s", "pusht", "", tuple(conditions)), env)
        suites.check_env_shows(suites.Suite("s", "pusht", "", tuple(conditions)), shown)
    assert suites.env_for(colour, env) is env
    assert perturb.draws_textures(perturb.BackgroundTexture(table))
    assert not perturb.draws_textures(perturb.BackgroundTexture(()))  # colour only


def test_shown_spares_leave_nominal_frames_pixel_identical(scene, shown_scene):
    _, _, base, frames = scene
    got = jax.tree.map(np.asarray, shown_scene[1](base))  # parked under the table
    np.testing.assert_array_equal(got.rgb, frames.rgb)
    np.testing.assert_array_equal(got.seg, frames.seg)


def test_distractors_appear_on_the_table_and_change_only_their_pixels(scene, shown_scene):
    _, _, base, frames = scene
    env, render = shown_scene
    spares, factor = suites.geom_ids(env, "pusht", "distractors"), _distractor_factor(env)
    parked = env.mj_model.geom_pos[list(spares)]  # the distractor body sits at the origin
    (x0, y0), (x1, y1) = suites.TABLE_REGIONS["pusht"]
    seen = np.zeros(len(spares), int)
    for key in range(4):
        variation = factor.sample(jax.random.key(key), base)
        placed = parked + np.asarray(variation.geom_pos_offset)[list(spares)]
        others = np.delete(np.asarray(variation.geom_pos_offset), spares, axis=0)
        assert not others.any()  # only the distractors move
        assert np.all((x0 <= placed[:, 0]) & (placed[:, 0] <= x1))
        assert np.all((y0 <= placed[:, 1]) & (placed[:, 1] <= y1))
        # Resting on the table: box half height 1.5 cm, capsule 1.2 + 1.5 cm, sphere 1.5 cm.
        np.testing.assert_allclose(placed[:, 2], [0.015, 0.027, 0.015], atol=1e-6)
        new = jax.tree.map(np.asarray, render(variation))
        on_distractor = np.isin(new.seg, spares)
        changed = np.any(new.rgb != frames.rgb, axis=-1)
        assert not (changed & ~on_distractor).any()  # no pixel changes elsewhere
        np.testing.assert_array_equal(new.seg[~on_distractor], frames.seg[~on_distractor])
        seen += [np.any(new.seg == g) for g in spares]
    assert np.all(seen > 0), seen  # every distractor shows up at 24 px


def test_distractor_region_is_in_the_scene_cameras_view():
    mj = registry.make("pusht", render=False).mj_model
    data = mujoco.MjData(mj)
    mujoco.mj_forward(mj, data)
    cam = mj.camera("scene").id
    xpos, xmat = data.cam_xpos[cam], data.cam_xmat[cam].reshape(3, 3)
    tan_half = np.tan(np.deg2rad(mj.cam_fovy[cam]) / 2)
    (x0, y0), (x1, y1) = suites.TABLE_REGIONS["pusht"]
    for corner in itertools.product((x0, x1), (y0, y1), (0.0, 0.054)):  # table, capsule top
        p = xmat.T @ (np.asarray(corner) - xpos)  # camera frame, looking along -z
        assert np.all(np.abs(p[:2] / -p[2]) < tan_half), corner  # square image


def test_distractor_placement_reads_the_model():
    env = registry.make("pusht", render=False)
    spares = suites.geom_ids(env, "pusht", "distractors")
    parked, rest = perturb.distractor_placement(env.mj_model, spares)
    np.testing.assert_allclose(parked, [[-0.06, 0, -0.1], [0, 0, -0.1], [0.06, 0, -0.1]])
    np.testing.assert_allclose(rest, [0.015, 0.012 + 0.015, 0.015])
    assert all(
        env.mj_model.geom_contype[g] == env.mj_model.geom_conaffinity[g] == 0 for g in spares
    )
    # A box of half sizes (0.02, 0.01, 0.03) turned 90 deg about x stands 0.01 m high;
    # a capsule lying along x rests on its radius; a geom on a moving body is refused.
    turned = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><geom type="box" size="0.02 0.01 0.03" euler="90 0 0"/>'
        '<geom type="capsule" size="0.01 0.05" euler="0 90 0"/>'
        '<body><freejoint/><geom type="sphere" size="0.1"/></body></worldbody></mujoco>'
    )
    _, rest = perturb.distractor_placement(turned, (0, 1))
    np.testing.assert_allclose(rest, [0.01, 0.01], atol=1e-6)
    with pytest.raises(ValueError, match="static"):
        perturb.distractor_placement(turned, (2,))


def test_distractors_change_no_physics():
    # The added geoms: MuJoCo steps bit-identically with and without them, and MJX
    # reserves no contact slot for them. MuJoCo's own contacts step the "mjx-friction"
    # mechanics; gym-pusht's (the default) collide the tool and the T alone, in JAX.
    new = registry.make("pusht", render=False, mechanics="mjx-friction").mj_model
    old = _without_distractors()
    trajectories = []
    for mj in (new, old):
        data = mujoco.MjData(mj)
        data.qpos[:5] = [0.02, 0.1, 0.3, 0.0, 0.0]  # block x, y, yaw; tool x, y
        data.ctrl[:] = [0.05, 0.12]  # push the tool into the block
        qpos = []
        for _ in range(300):
            mujoco.mj_step(mj, data)
            qpos.append(data.qpos.copy())
        trajectories.append(np.stack(qpos))
    np.testing.assert_array_equal(trajectories[0], trajectories[1])
    assert np.abs(trajectories[0][-1, :3] - [0.02, 0.1, 0.3]).max() > 1e-3  # the block moved
    assert mjx.make_data(new).contact.dist.shape == mjx.make_data(old).contact.dist.shape


def _inputs_used(jaxpr, outvars):
    """Input variables of ``jaxpr`` that ``outvars`` depend on (conservatively: every
    output of an equation is taken to depend on all its inputs)."""
    needed = {v for v in outvars if not isinstance(v, jax.extend.core.Literal)}
    for eqn in reversed(jaxpr.eqns):
        if any(o in needed for o in eqn.outvars):
            needed.update(v for v in eqn.invars if not isinstance(v, jax.extend.core.Literal))
    return needed & set(jaxpr.invars)


def test_env_step_physics_ignores_the_variation(scene):
    # The offsets live in info["variation"], which only the renderer reads: in the traced
    # step (traced, not compiled), the next physics state uses none of the variation's
    # leaves, while the rendered observation does (the check sees a dependence).
    env, _, base, _ = scene
    state = jax.eval_shape(env.reset, jax.random.key(0))

    def step(variation, state):
        out = env.step(state.replace(info=dict(state.info, variation=variation)), jnp.zeros(2))
        return out.pipeline_state, out.obs["rgb"]

    jaxpr = jax.make_jaxpr(step)(base, state).jaxpr
    var_in = set(jaxpr.invars[: len(jax.tree.leaves(base))])
    num_physics = len(jax.tree.leaves(jax.eval_shape(step, base, state)[0]))
    assert not _inputs_used(jaxpr, jaxpr.outvars[:num_physics]) & var_in
    assert _inputs_used(jaxpr, jaxpr.outvars[num_physics:]) & var_in


# -- camera offsets from physical descriptions ------------------------------------------


def _camera_pose(mj_model, name):
    data = mujoco.MjData(mj_model)
    mujoco.mj_forward(mj_model, data)
    cam = mj_model.camera(name).id
    return data.cam_xpos[cam].copy(), data.cam_xmat[cam].reshape(3, 3).copy()


def test_parent_offsets_move_cameras_as_described():
    mj = registry.make("pusht", render=False).mj_model
    for name, world in (("scene", (0, 0, -0.09)), ("tool", (0, 0, -0.10))):
        offset = perturb.parent_offset_to_camera(mj, name, world)
        _, xmat = _camera_pose(mj, name)
        # The renderer moves the camera by xmat @ offset in the world frame; neither
        # parent (the world, the unrotated tool body) is rotated, so that is `world`.
        np.testing.assert_allclose(xmat @ offset, world, atol=1e-6)


def test_mount_rotation_matches_rotating_the_tool_body_in_mujoco():
    mj = registry.make("pusht", render=False).mj_model
    rotvec = perturb.euler_to_rotvec(np.deg2rad([5.0, 5.0, 5.0]), "XYZ")
    pos_off, rot_off = perturb.mount_rotation_to_camera(mj, "tool", rotvec)
    xpos, xmat = _camera_pose(mj, "tool")
    # Oracle: MuJoCo with the tool body itself rotated by the same rotation.
    turned = mujoco.MjModel.from_xml_path(str(pusht_env.XML_PATH))
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, rotvec / np.linalg.norm(rotvec), np.linalg.norm(rotvec))
    turned.body_quat[turned.body("tool").id] = quat
    want_pos, want_mat = _camera_pose(turned, "tool")
    np.testing.assert_allclose(xpos + xmat @ pos_off, want_pos, atol=1e-6)
    got_mat = xmat @ np.asarray(rotvec_to_mat(jnp.asarray(rot_off)))
    np.testing.assert_allclose(got_mat, want_mat, atol=1e-5)
    # The camera swings on its 30 cm mount: a few centimetres, not a rotation in place.
    assert 0.02 < np.linalg.norm(want_pos - xpos) < 0.06


def test_euler_to_rotvec_single_axis():
    np.testing.assert_allclose(
        perturb.euler_to_rotvec([np.deg2rad(5.0), 0.0, 0.0]), [np.deg2rad(5.0), 0, 0], atol=1e-9
    )
