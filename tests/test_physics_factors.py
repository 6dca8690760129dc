"""Physical factors as data on the batched MJX model: object size, friction and mass
(mjxrobust/physics.py), the tabletop env's episodes under them (envs/tabletop/env.py)
and the Colosseum factor suites that list them (lab/suites.py COLOSSEUM_PHYSICS)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from lab import suites
from mjxrobust import physics, render

# A free box on a plane pulled by a constant 5 N force at its centre of mass: how far it
# slides depends on its mass (a = (F - mu m g) / m) and its friction (against the
# plane's 0.5, MuJoCo's max rule lets a box above 0.5 decide).
_PULL_XML = """
<mujoco>
  <option timestep="0.002"/>
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.1" friction="0.5 0.005 0.0001"/>
    <body name="box" pos="0 0 0.01">
      <freejoint name="box"/>
      <geom name="box" type="box" size="0.03 0.025 0.01" mass="{mass}"
            friction="{friction} 0.005 0.0001"/>
    </body>
  </worldbody>
</mujoco>
"""
_NOMINAL = {"mass": 0.1, "friction": 0.6}
_EPISODES = ({"mass": 0.3, "friction": 0.9}, {"mass": 0.5, "friction": 0.7})
_STEPS = 150


def _push_model(**values):
    return mujoco.MjModel.from_xml_string(_PULL_XML.format(**{**_NOMINAL, **values}))


def _run(sys, steps=_STEPS):
    data = mjx.make_data(sys)
    data = data.replace(xfrc_applied=data.xfrc_applied.at[1, 0].set(5.0))  # 5 N along +x

    def body(d, _):
        d = mjx.step(sys, d)
        return d, d.qpos

    return jax.lax.scan(body, data, None, length=steps)[1]  # [T, nq]


def test_batched_step_matches_separately_built_models():
    # Two episodes that differ only in the box's mass and friction, stepped in one vmap
    # over the nominal model with those fields replaced, against two models compiled
    # from MJCF with those values (MuJoCo computes their inertias and inverse weights).
    nominal = _push_model()
    box = nominal.body("box").id
    box_geoms = ((nominal.geom("box").id,),)
    sys = mjx.put_model(nominal)

    def variation(mass, friction):
        key, base = jax.random.key(0), physics.nominal(nominal)
        # point-mass draws: low == high gives the episode's exact value
        pv = physics.ObjectMass.make(nominal, (box,), mass, mass).sample(key, base)
        return physics.ObjectFriction(box_geoms, friction, friction).sample(key, pv)

    per_episode = [variation(e["mass"], e["friction"]) for e in _EPISODES]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *per_episode)  # leaves [2, ...]
    batched = np.asarray(jax.jit(jax.vmap(lambda pv: _run(physics.apply(sys, pv))))(stacked))
    run = jax.jit(_run)
    for i, values in enumerate(_EPISODES):
        reference = np.asarray(run(mjx.put_model(_push_model(**values))))
        np.testing.assert_allclose(batched[i], reference, atol=2e-5, err_msg=str(values))
    # the two episodes differ (the heavier box slides less far): the factor is not a no-op
    assert batched[0, -1, 0] - batched[1, -1, 0] > 0.02


def test_mass_factor_scales_inertia_and_inverse_weights_as_mujoco_does():
    nominal = _push_model()
    heavy = _push_model(mass=0.4)
    box = nominal.body("box").id
    factor = physics.ObjectMass.make(nominal, (box,), 0.4, 0.4)
    pv = factor.sample(jax.random.key(1), physics.nominal(nominal))
    for field in ("body_mass", "body_inertia", "body_subtreemass", "body_invweight0",
                  "dof_invweight0"):  # fmt: skip
        np.testing.assert_allclose(
            np.asarray(getattr(pv, field)), getattr(heavy, field), rtol=1e-5, err_msg=field
        )


# A sphere resting on a plane, seen from straight above by a 64x64 camera.
_SPHERE_XML = """
<mujoco><asset><material name="m"/></asset><worldbody>
  <geom name="floor" type="plane" size="1 1 0.1" material="m"/>
  <body name="ball" pos="0 0 0.03"><freejoint/>
    <geom name="ball" type="sphere" size="0.03" mass="0.2"/></body>
  <body name="brick" pos="0.2 0 0.01"><freejoint/>
    <geom name="brick" type="box" size="0.02 0.01 0.01" pos="0.01 0 0" mass="0.1"/></body>
  <camera name="top" pos="0 0 0.5" fovy="30"/>
  <light name="sun" pos="0 0 1" dir="0 0 -1" directional="true"/>
</worldbody></mujoco>
"""


def test_size_scales_geoms_mass_rest_height_and_rendered_extent():
    mj = mujoco.MjModel.from_xml_string(_SPHERE_XML)
    ball, brick = mj.body("ball").id, mj.body("brick").id
    s = 1.5
    factor = physics.ObjectSize.make(mj, (ball, brick), s, s)
    pv = factor.sample(jax.random.key(0), physics.nominal(mj))
    g_ball, g_brick = mj.geom("ball").id, mj.geom("brick").id
    # by hand: radius 0.03 -> 0.045; the brick's half sizes and its offset in its body
    # x 1.5; mass x s^3, inertia x s^5; each body lifted by (s - 1) x its origin's
    # height above its lowest point (0.03 and 0.01)
    np.testing.assert_allclose(pv.geom_size[g_ball, 0], 0.045, rtol=1e-6)
    np.testing.assert_allclose(pv.geom_size[g_brick], [0.03, 0.015, 0.015], rtol=1e-6)
    np.testing.assert_allclose(pv.geom_pos[g_brick], [0.015, 0.0, 0.0], rtol=1e-6)
    np.testing.assert_allclose(pv.body_mass[ball], 0.2 * s**3, rtol=1e-6)
    np.testing.assert_allclose(pv.body_inertia[ball], mj.body_inertia[ball] * s**5, rtol=1e-5)
    lift = np.zeros(mj.nq)
    lift[mj.jnt_qposadr[mj.body_jntadr[ball]] + 2] = 0.5 * 0.03
    lift[mj.jnt_qposadr[mj.body_jntadr[brick]] + 2] = 0.5 * 0.01
    np.testing.assert_allclose(pv.qpos_offset, lift, atol=1e-7)

    cams = render.make_cameras(mj, ("top",), 64, 64, textures=False)
    base = render.default_variation(mj, 1)

    @jax.jit
    def segmentation(pv):
        sys = physics.apply(mjx.put_model(mj), pv)
        data = mjx.make_data(sys).replace(qpos=jnp.asarray(mj.qpos0) + pv.qpos_offset)
        data = mjx.camlight(sys, mjx.kinematics(sys, data))
        return render.render(sys, data, cams, base).seg[0]  # [64, 64]

    # pinhole by hand: a sphere of radius r whose centre is D from the camera spans
    # 2 f r / sqrt(D^2 - r^2) pixels across, f = 32 / tan(15 deg)
    f = 32.0 / np.tan(np.deg2rad(15.0))
    for pv_i, r in ((physics.nominal(mj), 0.03), (pv, 0.045)):
        width = 2 * f * r / np.sqrt((0.5 - r) ** 2 - r**2)
        ball_pixels = np.asarray(segmentation(pv_i)) == g_ball
        for measured in (ball_pixels.sum(axis=0).max(), ball_pixels.sum(axis=1).max()):
            assert abs(int(measured) - width) <= 1.5, (r, int(measured), width)


def test_size_refuses_what_it_cannot_scale():
    mj = mujoco.MjModel.from_xml_string(
        """<mujoco><worldbody><body name="box"><joint type="slide"/><geom size="0.1"/>
        <body name="lid"><joint type="hinge"/><geom size="0.05"/></body></body>
        </worldbody></mujoco>"""
    )
    with pytest.raises(ValueError, match="'box' has child bodies \\['lid'\\]"):
        physics.ObjectSize.make(mj, (mj.body("box").id,), 0.9, 1.1)
    with pytest.raises(ValueError, match="0 < low <= high"):
        physics.ObjectMass.make(mj, (mj.body("lid").id,), 2.0, 1.0)


# The Colosseum's configs (colosseum/assets/configs/<task>.yaml, robot-colosseum at
# 098a910) of our ten tasks: their object_size, object_friction and object_mass entries.
COLOSSEUM_CONFIG = {
    "object-size": {"basketball_in_hoop", "close_box", "close_laptop_lid", "hockey",
                    "meat_on_grill", "open_drawer", "reach_and_drag", "scoop_with_spatula"},
    "receiver-size": {"basketball_in_hoop", "hockey", "reach_and_drag", "scoop_with_spatula"},
    "object-friction": {"hockey", "reach_and_drag", "scoop_with_spatula",
                        "slide_block_to_target"},
    "object-mass": {"hockey", "reach_and_drag", "scoop_with_spatula", "slide_block_to_target"},
}  # fmt: skip
# ... and their ranges, per entry
COLOSSEUM_RANGES = {
    ("hockey", "object-size"): [(0.95, 1.05)],
    ("hockey", "receiver-size"): [(0.75, 1.25)],
    ("hockey", "object-friction"): [(0.75, 1.0)],
    ("hockey", "object-mass"): [(0.1, 0.5)],
    ("reach_and_drag", "object-size"): [(0.8, 1.1)],
    ("reach_and_drag", "receiver-size"): [(0.5, 1.0)],
    ("reach_and_drag", "object-friction"): [(0.75, 1.0)],
    ("reach_and_drag", "object-mass"): [(0.5, 2.5)],
    ("scoop_with_spatula", "receiver-size"): [(0.75, 1.5)],
    ("scoop_with_spatula", "object-friction"): [(0.75, 1.0)],
    ("scoop_with_spatula", "object-mass"): [(1.0, 5.0), (0.1, 1.0)],
    ("slide_block_to_target", "object-friction"): [(0.75, 1.0)],
    ("slide_block_to_target", "object-mass"): [(1.0, 15.0)],
    ("basketball_in_hoop", "object-size"): [(0.75, 1.25)],
    ("basketball_in_hoop", "receiver-size"): [(0.75, 1.15)],
    ("meat_on_grill", "object-size"): [(0.65, 1.15)],
}


def test_suites_list_the_tasks_the_colosseum_configs_list():
    from envs.tabletop import tasks

    for factor, expected in COLOSSEUM_CONFIG.items():
        declared = {t for t, f in suites.COLOSSEUM_PHYSICS.items() if factor in f}
        left_out = {t for t, f in suites.COLOSSEUM_PHYSICS_LEFT_OUT.items() if factor in f}
        assert declared | left_out == expected, factor
        assert not declared & left_out, factor
    assert suites.COLOSSEUM_PHYSICS_LEFT_OUT["close_box"]["object-size"]
    ranges = {
        (t, f): [(lo, hi) for _, lo, hi, _ in entries]
        for t, fs in suites.COLOSSEUM_PHYSICS.items() for f, entries in fs.items()
    }  # fmt: skip
    assert ranges == COLOSSEUM_RANGES
    assert set(suites.COLOSSEUM_PHYSICS) <= set(tasks.TASKS)


def test_left_out_sizes_are_refused_by_the_factor():
    # The tasks that leave object size out because their object is articulated: the
    # factor itself refuses their bodies.
    from envs.tabletop.env import Tabletop, TabletopConfig

    for task in ("close_box", "close_laptop_lid", "open_drawer"):
        env = Tabletop(TabletopConfig(task=task, render=False))
        bodies = suites._role_bodies(env, task, ("object",))
        with pytest.raises(ValueError, match="child bodies"):
            physics.ObjectSize.make(env.mj_model, bodies, 0.75, 1.0)


def test_colosseum_factors_suite_conditions():
    from envs.tabletop.env import Tabletop, TabletopConfig

    env = Tabletop(TabletopConfig(task="hockey", render=False))
    suite = suites.make_suite("colosseum-factors", env)
    names = suite.condition_names
    assert names[-4:] == ["object-size", "receiver-size", "object-friction", "object-mass"]
    assert suite.has_physics and not suite.select(["light-colour"]).has_physics
    (mass,) = suite.conditions[-1].physics
    assert (mass.low, mass.high, mass.body_ids) == (
        0.1,
        0.5,
        (env.mj_model.body("hockey_ball").id,),
    )
    env = Tabletop(TabletopConfig(task="move_hanger", render=False))
    assert not suites.make_suite("colosseum-factors", env).has_physics
    # every task's declared entries build (its roles name bodies the factors can take)
    for task, declared in suites.COLOSSEUM_PHYSICS.items():
        env = Tabletop(TabletopConfig(task=task, render=False))
        conds = suites.physics_conditions(env, task)
        assert {c.name for c in conds} == set(declared), task
        assert all(len(c.physics) == len(declared[c.name]) for c in conds), task


@pytest.mark.slow
def test_env_episodes_under_the_size_factor():
    # reach_and_drag's cube (receiver size, U(0.5, 1.0)) through the evaluation's own
    # path: per episode its geom, resting height and success constant follow the draw,
    # and a batched step runs the episodes under their own models.
    from envs.tabletop.env import Tabletop, TabletopConfig
    from eval import robustness

    env = Tabletop(TabletopConfig(task="reach_and_drag", height=8, width=8))
    suite = suites.make_suite("colosseum-factors", env).select(["receiver-size"])
    wrapped = robustness.suite_wrapper(env, suite, len(env.camera_names), jnp.int32(0))
    keys = jax.random.split(jax.random.key(3), 3)
    state = jax.jit(jax.vmap(wrapped.reset))(keys)
    cube = env.mj_model.geom("cube").id
    s = np.asarray(state.info["physics"].geom_scale[:, cube])
    assert np.all((s >= 0.5) & (s <= 1.0)) and np.ptp(s) > 0
    np.testing.assert_allclose(state.info["physics"].geom_size[:, cube, 0], 0.025 * s, rtol=1e-6)
    q = np.asarray(state.pipeline_state.qpos)[:, 9:12]  # the cube's free joint position
    np.testing.assert_allclose(q[:, 2], 0.025 * s, atol=1e-6)  # resting on the table
    halves = jax.vmap(lambda info: env.episode_task(info).cube_half)(state.info)
    np.testing.assert_allclose(halves, 0.025 * s, rtol=1e-6)
    hold = jnp.tile(jnp.asarray([0.0] * 6 + [-1.0]), (3, 1))
    nxt = jax.jit(jax.vmap(wrapped.step))(state, hold)
    # a resting cube stays put on the table at its own height
    np.testing.assert_allclose(np.asarray(nxt.pipeline_state.qpos)[:, 11], 0.025 * s, atol=1e-3)


def test_contact_sheet_and_bench_flags_are_checked():
    from envs.tabletop.env import Tabletop, TabletopConfig
    from eval import bench
    from eval import contact_sheet as cs

    with pytest.raises(ValueError, match="not a physical factor"):
        cs.ContactSheetConfig(env=("hockey",), factor="object-color").validate()
    with pytest.raises(ValueError, match="needs --env"):
        cs.ContactSheetConfig(factor="object-size").validate()
    env = Tabletop(TabletopConfig(task="move_hanger", render=False))
    with pytest.raises(ValueError, match="'move_hanger' has no physical factors"):
        bench.with_physics_factors(env)
    env = Tabletop(TabletopConfig(task="close_box", render=False))
    with pytest.raises(ValueError, match="articulated"):
        cs.physics_rows(env, "object-size", 0, 1)
    assert bench.physics_factor_names("hockey") == [
        "object-friction", "object-mass", "object-size", "receiver-size"
    ]  # fmt: skip


@pytest.mark.slow
def test_contact_sheet_of_object_size_shows_the_range_ends():
    from envs import registry
    from eval import contact_sheet as cs

    env = registry.make("basketball_in_hoop", height=24, width=24, render=True)
    labels, images = cs.physics_rows(env, "object-size", 0, 1)
    assert labels[:3] == ["Nominal", "Object size 0.75 (low end)", "Object size 1.25 (high end)"]
    assert images.shape == (4, 4, 24, 24, 3)
    # the ball's orange covers more pixels the larger it is (every camera together)
    orange = (images[..., 0] > 150) & (images[..., 1] < 120) & (images[..., 2] < 80)
    low, nominal, high = orange[1].sum(), orange[0].sum(), orange[2].sum()
    assert low < nominal < high, (low, nominal, high)
