"""The Colosseum's seven variation factors on the tabletop scene, its suites and the contact sheet.

Every factor is checked against the renderer's segmentation of one nominal frame
(pixels it may change vs pixels it must leave alone), as tests/test_perturb.py
does for Push-T. Compiled functions are shared through module fixtures: one
24 px slide-block-to-target env whose jitted render takes the variation as its
argument, and one for close laptop lid (its object colour only).
"""

from __future__ import annotations

import copy
import itertools
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs import registry
from envs.tabletop import boxplace, robot, scene, tasks
from envs.tabletop.env import Tabletop, TabletopConfig
from eval import contact_sheet, robustness
from lab import suites
from mjxrobust import perturb
from mjxrobust import render as render_lib

SIDE = 24
# Every registered tabletop task: a new one declares its Colosseum factor targets in its
# task class (colosseum_parts, colosseum_distractors).
TASK_NAMES = tuple(contact_sheet.tabletop_tasks())
# The Colosseum's tasks, on DisDP's four cameras (the box pick-and-place stand-ins have
# two and their own suites: tests/test_tabletop_boxplace.py).
COLOSSEUM_NAMES = tuple(t for t in TASK_NAMES if t not in boxplace.TASKS)


def _layout_qpos(env):
    """A fixed reset state: block and target in front of the robot, seen by every camera."""
    if env.task.name == "slide_block_to_target":
        half = env.task.block_half
        layout = tasks.Layout(jnp.array([0.05, 0.08, half, 0.3]), jnp.array([0.1, -0.1, 0.0]))
    else:
        layout = env.task.sample_layout(jax.random.key(0))
    task_q = env.task.layout_qpos(layout)
    return jnp.concatenate([jnp.asarray(env.rest_qpos), jnp.asarray(task_q, jnp.float32)])


def _scene(task):
    env = Tabletop(TabletopConfig(task=task, height=SIDE, width=SIDE))
    qpos = _layout_qpos(env)
    render = jax.jit(lambda variation: env.render_qpos(qpos, variation))
    base = env.default_variation(jax.random.key(0))
    frames = jax.tree.map(np.asarray, render(base))
    return SimpleNamespace(env=env, qpos=qpos, render=render, base=base, frames=frames)


@pytest.fixture(scope="module")
def block():
    """The 24 px slide-block-to-target env, its jitted render and nominal frames."""
    return _scene("slide_block_to_target")


@pytest.fixture(scope="module")
def laptop():
    return _scene("close_laptop_lid")


def _factor(env, name):
    """The suite's factor of variation ``name`` (as ``colosseum-variations`` builds it)."""
    (cond,) = suites.make_suite("colosseum-variations", env).select([name]).conditions
    return perturb.Compose(cond.factors)


def _roles(env):
    task = env.task.name
    return {r: suites.geom_ids(env, task, r) for r in ("object", "table", "background")}


def _draw(s, factor, key=3):
    new = jax.tree.map(np.asarray, s.render(factor.sample(jax.random.key(key), s.base)))
    return np.any(new.rgb != s.frames.rgb, axis=-1), new  # changed [C, H, W]


# variation -> (pixels it may change, by the nominal segmentation; least fraction of
# those it must change). Light colour may not change every hit pixel: a wall facing
# away from the light gets ambient light only.
APPEARANCE = {
    "object-colour": ("object", 0.9),
    "table-colour": ("table", 0.9),
    "table-texture": ("table", 0.3),
    "background-texture": ("background", 0.9),
    "light-colour": ("hit", 0.5),
}


def _intended(seg, role, roles):
    if role == "hit":
        return seg >= 0
    if role == "background":  # the room, and any ray that misses it
        return np.isin(seg, roles["background"]) | (seg == -1)
    return np.isin(seg, roles[role])


@pytest.mark.parametrize("name", sorted(APPEARANCE))
def test_appearance_factor_changes_only_its_pixels(block, name):
    role, min_fraction = APPEARANCE[name]
    roles = _roles(block.env)
    changed, new = _draw(block, _factor(block.env, name))
    np.testing.assert_array_equal(new.seg, block.frames.seg)  # same geometry
    np.testing.assert_array_equal(new.depth, block.frames.depth)
    intended = _intended(block.frames.seg, role, roles)
    assert intended.sum() >= 8, f"the test frame shows too few {role} pixels"
    outside = changed & ~intended
    assert not outside.any(), f"{name} changed {outside.sum()} pixels outside {role}"
    assert changed[intended].mean() >= min_fraction, changed[intended].mean()


def test_every_fixed_camera_sees_table_and_room(block):
    roles, seg = _roles(block.env), block.frames.seg
    for cam in ("left_shoulder", "right_shoulder", "front"):
        c = suites.camera_index(block.env, cam)
        assert np.isin(seg[c], roles["table"]).mean() > 0.3, cam
        assert np.isin(seg[c], roles["background"]).sum() >= 10, cam  # walls beyond the table
    assert not (seg == -1).any()  # the room closes every view: no empty background


def test_object_colour_recolours_the_whole_laptop_only(laptop):
    roles = _roles(laptop.env)
    changed, new = _draw(laptop, _factor(laptop.env, "object-colour"))
    np.testing.assert_array_equal(new.seg, laptop.frames.seg)
    on_laptop = np.isin(laptop.frames.seg, roles["object"])
    assert on_laptop.sum() > 20 and changed[on_laptop].mean() > 0.9
    assert not (changed & ~on_laptop).any()
    # The Colosseum colours each target shape on its own (base_visual, lid_visual): the
    # base and the lid draw their colours independently, so over 40 episodes they
    # differ in most (the same colour twice has probability 1/20 per episode).
    factor = _factor(laptop.env, "object-colour")
    rgbs = jax.vmap(lambda k: factor.sample(k, laptop.base).geom_rgb)(
        jax.random.split(jax.random.key(3), 40)
    )
    rgb = np.asarray(rgbs)[:, list(roles["object"])]
    differ = np.any(rgb[:, 0] != rgb[:, 1], axis=-1)
    assert differ.mean() >= 0.75, differ.mean()


def test_camera_pose_moves_the_fixed_cameras_only(block):
    env = block.env
    wrist = suites.camera_index(env, robot.WRIST_CAMERA)
    changed, new = _draw(block, _factor(env, "camera-pose"))
    np.testing.assert_array_equal(new.rgb[wrist], block.frames.rgb[wrist])  # on the robot
    for cam in ("left_shoulder", "right_shoulder", "front"):
        c = suites.camera_index(env, cam)
        assert changed[c].sum() > 10, cam
        assert np.any(new.seg[c] != block.frames.seg[c]), cam


# -- spare distractors and the room -------------------------------------------------------


def _model_without(task, bodies):
    """The task's scene with ``bodies`` deleted: the model as it was before them, with
    the solver iterations ``env.build_mj_model`` gives the task's scene."""
    spec = mujoco.MjSpec.from_string(scene.build_xml(task.asset_xml(), task.body_xml()))
    for name in bodies:
        spec.delete(spec.body(name))
    m = spec.compile()
    iterations = getattr(task, "solver_iterations", None)
    if iterations is not None:
        m.opt.iterations = max(m.opt.iterations, iterations)
        m.opt.ls_iterations = max(m.opt.ls_iterations, iterations)
    return m


def test_room_and_distractors_are_static_visual_geoms_appended_last(block):
    mj = block.env.mj_model
    old = _model_without(block.env.task, (scene.DISTRACTORS,))
    spares = suites.geom_ids(block.env, block.env.task.name, "distractors")
    assert spares == tuple(range(old.ngeom, mj.ngeom)) and len(spares) == 4
    allowed = {mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CAPSULE}
    allowed |= {mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_ELLIPSOID}
    assert {mujoco.mjtGeom(mj.geom_type[g]) for g in spares} == allowed  # one of each
    for g in spares + suites.geom_ids(block.env, block.env.task.name, "background"):
        assert mj.geom_contype[g] == mj.geom_conaffinity[g] == 0, mj.geom(g).name
        assert mj.body_weldid[mj.geom_bodyid[g]] == 0, mj.geom(g).name  # static


def test_parked_distractors_leave_nominal_frames_pixel_identical(block):
    # Oracle: the same state rendered by the scene built without the distractors' body.
    old = _model_without(block.env.task, (scene.DISTRACTORS,))
    model = mjx.put_model(old)
    cams = render_lib.make_cameras(old, block.env.camera_names, SIDE, SIDE)

    @jax.jit
    def render_old(qpos):
        data = mjx.camlight(model, mjx.kinematics(model, mjx.make_data(model).replace(qpos=qpos)))
        return render_lib.render(
            model, data, cams, render_lib.default_variation(old, cams.num_cams)
        )

    want = jax.tree.map(np.asarray, render_old(block.qpos))
    np.testing.assert_array_equal(block.frames.rgb, want.rgb)
    np.testing.assert_array_equal(block.frames.seg, want.seg)
    # Same hits; XLA vectorises the per-geom ray distances of the two models differently,
    # so depths agree to float32 rounding only.
    np.testing.assert_allclose(block.frames.depth, want.depth, rtol=1e-5)


def test_distractors_appear_on_the_table_and_change_only_their_pixels(block):
    # The suite's env: cameras that also see the spare geoms (suites.env_for).
    env = suites.env_for(suites.make_suite("colosseum-variations", block.env), block.env)
    assert env.cameras.geomgroup[render_lib.SPARE_GROUP] == 1
    render = jax.jit(lambda variation: env.render_qpos(block.qpos, variation))
    np.testing.assert_array_equal(np.asarray(render(block.base).rgb), block.frames.rgb)
    spares = list(suites.geom_ids(env, env.task.name, "distractors"))
    factor = _factor(env, "distractors")
    parked = env.mj_model.geom_pos[spares]  # the distractors' body sits at the origin
    _, rest = perturb.distractor_placement(env.mj_model, spares)
    # Resting on the table: box half height 2.5 cm, upright capsule 2 + 2.5 cm, sphere 3 cm,
    # ellipsoid 2 cm.
    np.testing.assert_allclose(rest, [0.025, 0.045, 0.03, 0.02], atol=1e-6)
    (x0, y0), (x1, y1) = suites.TABLE_REGIONS[env.task.name]
    seen = np.zeros(len(spares), int)
    (dist,) = perturb.leaf_factors(factor)
    assert dist.count == 2  # The Colosseum's slide_block_to_target config spawns two
    for key in range(8):
        variation = factor.sample(jax.random.key(key), block.base)
        offsets = np.asarray(variation.geom_pos_offset)
        assert not np.delete(offsets, spares, axis=0).any()  # only the distractors move
        moved = np.linalg.norm(offsets[spares], axis=-1) > 0.1
        assert moved.sum() == 2  # two of the four on the table, two still parked
        placed = (parked + offsets[spares])[moved]
        assert np.all((x0 <= placed[:, 0]) & (placed[:, 0] <= x1))
        assert np.all((y0 <= placed[:, 1]) & (placed[:, 1] <= y1))
        np.testing.assert_allclose(placed[:, 2], np.asarray(rest)[moved], atol=1e-6)
        new = jax.tree.map(np.asarray, render(variation))
        on_distractor = np.isin(new.seg, spares)
        changed = np.any(new.rgb != block.frames.rgb, axis=-1)
        assert not (changed & ~on_distractor).any()  # no pixel changes elsewhere
        np.testing.assert_array_equal(new.seg[~on_distractor], block.frames.seg[~on_distractor])
        seen += [np.any(new.seg == g) for g in spares]
    assert np.all(seen > 0), seen  # every distractor shows up at 24 px (which two: random)


def test_distractor_region_is_in_the_shoulder_and_front_views(block):
    mj = block.env.mj_model
    data = mujoco.MjData(mj)
    mujoco.mj_forward(mj, data)
    (x0, y0), (x1, y1) = scene.DISTRACTOR_REGION
    top = 0.09  # the upright capsule's top, the tallest distractor
    for name in ("left_shoulder", "right_shoulder", "front"):
        cam = mj.camera(name).id
        xpos, xmat = data.cam_xpos[cam], data.cam_xmat[cam].reshape(3, 3)
        tan_half = np.tan(np.deg2rad(mj.cam_fovy[cam]) / 2)
        for corner in itertools.product((x0, x1), (y0, y1), (0.0, top)):
            p = xmat.T @ (np.asarray(corner) - xpos)  # camera frame, looking along -z
            assert np.all(np.abs(p[:2] / -p[2]) < tan_half), (name, corner)  # square image


REACH_DOWN = np.array([0.0, 1.2, 0.0, -0.1, 0.0, 1.0, 0.0, 0.04, 0.04])  # rad, rad, ..., m


@pytest.mark.parametrize("task_name", TASK_NAMES)
def test_room_and_distractors_change_no_physics(task_name):
    # MuJoCo steps bit-identically with and without the room and the distractors, the
    # qpos layout is the same, and MJX reserves no contact slot for them.
    task = tasks.make_task(task_name)
    new = Tabletop(TabletopConfig(task=task_name, render=False)).mj_model
    old = _model_without(task, (scene.ROOM, scene.DISTRACTORS))
    assert new.nq == old.nq == robot.NQ + task.nq and new.nv == old.nv
    assert robot.robot_ids(new) == robot.robot_ids(old)
    layout = task.sample_layout(jax.random.key(1))
    trajectories, contacts = [], []
    for mj in (new, old):
        data = mujoco.MjData(mj)
        data.qpos[: robot.NQ] = robot.REST_Q + (0.0, 0.0)
        data.qpos[robot.NQ :] = np.asarray(task.layout_qpos(layout))
        if task_name == "slide_block_to_target":
            data.qpos[robot.NQ + 2] += 0.03  # the block drops onto the table
        # Shoulder and wrist bent forward: the hand presses down onto the table (or the
        # laptop, whose base then stops it), fingers open.
        data.ctrl[:] = np.asarray(robot.REST_Q + (0.0, 0.0)) + REACH_DOWN
        qpos, ncon = [], 0
        for _ in range(400):
            mujoco.mj_step(mj, data)
            qpos.append(data.qpos.copy())
            ncon = max(ncon, data.ncon)
        trajectories.append(np.stack(qpos))
        contacts.append(ncon)
    np.testing.assert_array_equal(trajectories[0], trajectories[1])
    assert contacts[0] == contacts[1] > 0  # something touched: the contacts are compared
    assert np.abs(trajectories[0][-1, :7] - robot.REST_Q).max() > 0.1  # the arm moved
    assert mjx.make_data(new).contact.dist.shape == mjx.make_data(old).contact.dist.shape


# -- suites -------------------------------------------------------------------------------


CAMS = scene.CAMERA_ORDER  # 0 left, 1 right, 2 wrist, 3 front
VARIATIONS = [
    "no-variation",
    "background-texture",
    "camera-pose",
    "distractors",
    "light-colour",
    "object-colour",
    "table-colour",
    "table-texture",
]
MASKS = {  # DisDP Table 3's columns name the masked cameras
    "mask:left_shoulder": (0.0, 1.0, 1.0, 1.0),
    "mask:right_shoulder": (1.0, 0.0, 1.0, 1.0),
    "mask:wrist": (1.0, 1.0, 0.0, 1.0),
    "mask:front": (1.0, 1.0, 1.0, 0.0),
    "mask:left_shoulder+right_shoulder": (0.0, 0.0, 1.0, 1.0),  # 01: wrist and front kept
    "mask:right_shoulder+wrist": (1.0, 0.0, 0.0, 1.0),  # 12: left shoulder and front kept
}


@pytest.fixture(scope="module")
def envs():
    return {t: registry.make(t, render=False) for t in COLOSSEUM_NAMES}


@pytest.mark.parametrize("task_name", COLOSSEUM_NAMES)
def test_tabletop_suites_expand_to_the_expected_conditions(envs, task_name):
    env = envs[task_name]
    noise = suites.make_suite("colosseum-noise", env)
    assert noise.task == task_name and noise.has_masks
    # DisDP Table 2's rows: each camera noisy, then the pairs 01 and 12 noisy together.
    groups = [*CAMS, "left_shoulder+right_shoulder", "right_shoulder+wrist"]
    assert noise.condition_names == ["nominal"] + [
        f"noise:{g}@{m:.2f}" for g in groups for m in (0.75, 0.5, 0.25)
    ]
    front = [c for c in noise.conditions if c.axis == "front"]
    assert [c.mask for c in front] == [(1, 1, 1, 0.75), (1, 1, 1, 0.5), (1, 1, 1, 0.25)]
    assert [c.level for c in front] == [0.25, 0.5, 0.75]
    pair = [c for c in noise.conditions if c.axis == "right_shoulder+wrist"]
    assert [c.mask for c in pair] == [(1, m, m, 1) for m in (0.75, 0.5, 0.25)]
    assert pair[0].label == "right_shoulder + wrist noisy (12), M = 0.75"
    mask = suites.make_suite("colosseum-mask", env)
    assert [(c.name, c.mask) for c in mask.conditions] == [("nominal", None), *MASKS.items()]
    grid = suites.make_suite("colosseum-variations", env)
    assert len(grid.conditions) == 8 * 7 and grid.task == task_name
    assert [c.name for c in grid.conditions if c.mask is None] == VARIATIONS
    assert grid.condition_names[:7] == ["no-variation"] + [f"no-variation x {m}" for m in MASKS]
    cond = grid.select(["table-texture x mask:right_shoulder+wrist"]).conditions[0]
    assert cond.mask == MASKS["mask:right_shoulder+wrist"]
    assert isinstance(cond.factors[0], perturb.ProceduralTexture)
    (pose,) = grid.select(["camera-pose"]).conditions[0].factors
    assert pose.cameras == (0, 1, 3)  # the fixed cameras: the wrist camera rides the robot
    # Every condition samples a variation of the env's shapes, all behind one lax.switch.
    base = env.default_variation(jax.random.key(0))
    sample_fn = robustness.make_suite_sample_fn(grid, 4, jnp.int32(0))
    variation, m, _ = jax.eval_shape(lambda k: sample_fn(k, base), jax.random.key(0))
    assert jax.tree.map(lambda x: x.shape, variation) == jax.tree.map(lambda x: x.shape, base)
    assert m.shape == (4,)


def test_tabletop_suites_keep_the_overhead_camera_reliable():
    env = Tabletop(TabletopConfig(render=False, overhead=True))
    mask = suites.make_suite("colosseum-mask", env)
    assert mask.conditions[-1].mask == (1.0, 0.0, 0.0, 1.0, 1.0)
    noise = suites.make_suite("colosseum-noise", env)
    assert len(noise.conditions) == 1 + 6 * 3
    assert noise.conditions[-1].mask == (1.0, 0.25, 0.25, 1.0, 1.0)


def test_suites_refuse_the_wrong_task(envs):
    pusht = registry.make("pusht", render=False)
    with pytest.raises(ValueError, match="is for Push-T, not 'close_laptop_lid'"):
        suites.make_suite("pusht-colosseum", envs["close_laptop_lid"])
    with pytest.raises(ValueError, match="is for the tabletop tasks .* not 'pusht'"):
        suites.make_suite("colosseum-mask", pusht)
    unknown = copy.copy(envs["slide_block_to_target"])
    unknown.task = SimpleNamespace(name="stack_cups")
    with pytest.raises(ValueError, match="'stack_cups' has no geom roles; give its task class"):
        suites.make_suite("colosseum-variations", unknown)


# -- contact sheet ------------------------------------------------------------------------


def test_contact_sheet_writes_one_row_per_variation_and_one_column_per_camera(tmp_path):
    import imageio.v3 as iio
    import tyro

    out = tmp_path / "sheet.png"
    args = ["--env", "close_laptop_lid", "--out", str(out), "--resolution", "8", "--seed", "2"]
    cfg = tyro.cli(contact_sheet.ContactSheetConfig, args=args)
    assert contact_sheet.contact_sheet(cfg, progress=False) == out
    image = iio.imread(out)
    tile = round(100 * contact_sheet.TILE_INCHES)  # pixels per image at 100 dpi
    assert image.shape[:2] == (len(VARIATIONS) * tile, len(CAMS) * tile)
    assert image[..., :3].std() > 10  # pictures and labels, not a blank page
    assert {"slide_block_to_target", "close_laptop_lid"} <= set(TASK_NAMES)
    assert "pusht" not in TASK_NAMES
    with pytest.raises(ValueError, match="not a tabletop task"):
        contact_sheet.ContactSheetConfig(env=("pusht",)).validate()
