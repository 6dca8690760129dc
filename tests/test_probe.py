"""``eval.probe``: ridge R^2 against least squares and by hand, the episode split, the qpos
names, the rows of a disentangled run, and the command on the test run's smoke run."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest

from eval import probe


def _r2(y, pred):
    return 1.0 - np.sum((y - pred) ** 2, 0) / np.sum((y - y.mean(0)) ** 2, 0)


def test_ridge_r2_by_hand():
    # y = 2 x fitted exactly; held out, y = 2 x gives R^2 = 1, y = 2 x + 1 gives
    # predictions 6, 8 for 7, 9: residual 2, total 2, R^2 = 0.
    x_fit, y_fit = np.array([[0.0], [1.0], [2.0]]), np.array([[0.0], [2.0], [4.0]])
    x_test = np.array([[3.0], [4.0]])
    assert probe.ridge_r2(x_fit, y_fit, x_test, np.array([[6.0], [8.0]]), 0.0) == pytest.approx(
        [1.0]
    )
    assert probe.ridge_r2(x_fit, y_fit, x_test, np.array([[7.0], [9.0]]), 0.0) == pytest.approx(
        [0.0], abs=1e-9
    )


def test_ridge_r2_without_penalty_is_least_squares_and_the_penalty_shrinks():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(300, 6)) * rng.uniform(0.1, 5.0, 6) + rng.normal(size=6)
    w = rng.normal(size=(6, 3))
    y = x @ w + 0.3 * rng.normal(size=(300, 3))
    y[:, 2] = rng.normal(size=300)  # a column no feature explains
    fit, test = slice(0, 200), slice(200, None)
    design = np.c_[x[fit], np.ones(200)]
    coef = np.linalg.lstsq(design, y[fit], rcond=None)[0]
    want = _r2(y[test], np.c_[x[test], np.ones(100)] @ coef)
    got = probe.ridge_r2(x[fit], y[fit], x[test], y[test], 0.0)
    np.testing.assert_allclose(got, want, atol=1e-9)
    assert got[0] > 0.9 and got[1] > 0.9 and got[2] < 0.1
    # A heavy penalty pulls the read-out towards the mean: R^2 falls towards 0.
    shrunk = probe.ridge_r2(x[fit], y[fit], x[test], y[test], 100.0)
    assert np.all(shrunk[:2] < 0.3)
    # A constant feature is dropped, not divided by zero.
    with_const = np.c_[x, np.full(300, 4.0)]
    np.testing.assert_allclose(
        probe.ridge_r2(with_const[fit], y[fit], with_const[test], y[test], 0.0), got, atol=1e-9
    )


def test_split_states_keeps_whole_episodes_apart():
    fit, test = probe.split_states(10, 7, 50, seed=3)
    assert len(fit) == 40 and len(test) == 10
    fit_eps, test_eps = set(fit // 7), set(test // 7)
    assert not fit_eps & test_eps and len(fit_eps | test_eps) <= 10
    assert len(set(fit)) == len(fit) and fit.max() < 70 and test.max() < 70
    # More states than a side holds: all of that side.
    fit, test = probe.split_states(2, 5, 1000, seed=0)
    assert len(fit) == len(test) == 5
    with pytest.raises(ValueError, match="at least 2 episodes"):
        probe.split_states(1, 5, 10, seed=0)


def test_qpos_labels_name_every_coordinate_of_the_joints():
    xml = """<mujoco><worldbody>
      <body><joint name="slider" type="slide"/><geom size=".1"/>
        <body><joint name="hinge" type="hinge"/><geom size=".1"/></body></body>
      <body><freejoint name="free"/><geom size=".1"/></body>
    </worldbody></mujoco>"""

    class Env:
        mj_model = mujoco.MjModel.from_xml_string(xml)

    labels = probe.qpos_labels(Env(), 9)
    assert labels == ["slider", "hinge", *(f"free[{k}]" for k in range(7))]
    assert probe.qpos_labels(object(), 3) == ["q[0]", "q[1]", "q[2]"]


def test_orientations_are_probed_as_what_a_camera_tells_apart():
    xml = """<mujoco><worldbody>
      <body><joint name="slider" type="slide"/><geom size=".1"/>
        <body><joint name="yaw" type="hinge"/><geom size=".1"/>
          <body><joint name="elbow" type="hinge" limited="true" range="-1 1"/>
            <geom size=".1"/></body></body></body>
    </worldbody></mujoco>"""

    class Env:
        mj_model = mujoco.MjModel.from_xml_string(xml)

    rng = np.random.default_rng(0)
    q = np.stack([rng.normal(size=500), rng.uniform(-np.pi, np.pi, 500),
                  rng.uniform(-1, 1, 500)], 1)  # fmt: skip
    values, labels = probe.state_targets(Env(), q)
    assert labels == ["slider", "yaw cos", "yaw sin", "elbow"]
    np.testing.assert_allclose(values, np.stack([q[:, 0], np.cos(q[:, 1]), np.sin(q[:, 1]),
                                                 q[:, 2]], 1))  # fmt: skip
    # A free joint's quaternion: the first two columns of its rotation matrix, the same
    # for q and -q.
    free_xml = """<mujoco><worldbody><body><freejoint name="box"/><geom size=".1"/></body>
      </worldbody></mujoco>"""

    class Free:
        mj_model = mujoco.MjModel.from_xml_string(free_xml)

    quat = rng.normal(size=(50, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    qf = np.concatenate([rng.normal(size=(50, 3)), quat], 1)
    vf, lf = probe.state_targets(Free(), qf)
    assert lf == ["box[0]", "box[1]", "box[2]", "box R00", "box R10", "box R20", "box R01",
                  "box R11", "box R21"]  # fmt: skip
    for row, qu in zip(vf, quat, strict=True):
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, qu)
        np.testing.assert_allclose(row[3:], mat.reshape(3, 3)[:, :2].T.ravel(), atol=1e-12)
    flipped = np.concatenate([qf[:, :3], -quat], 1)
    np.testing.assert_allclose(probe.state_targets(Free(), flipped)[0], vf, atol=1e-12)
    # Without a model every coordinate stays as stored.
    raw, names = probe.state_targets(object(), q)
    assert names == ["q[0]", "q[1]", "q[2]"] and np.array_equal(raw, q)
    # Features that hold the angle exactly read (cos, sin) perfectly, yet the raw angle
    # only to R^2 = 6 / pi^2 = 0.61: 2 sin(yaw) explains 2 of its variance pi^2 / 3.
    feats = np.stack([np.cos(q[:, 1]), np.sin(q[:, 1])], 1)
    r2 = probe.ridge_r2(feats[:400], values[:400, 1:3], feats[400:], values[400:, 1:3], 0.0)
    assert np.all(r2 > 0.999)
    raw_r2 = probe.ridge_r2(feats[:400], q[:400, 1:2], feats[400:], q[400:, 1:2], 0.0)[0]
    assert abs(raw_r2 - 6 / np.pi**2) < 0.1


def test_rows_of_a_disentangled_run_read_out_what_each_embedding_holds():
    """Stand-in embeddings: the state is linear in camera 0's shared embedding only."""
    rng = np.random.default_rng(1)
    n, c, d = 400, 2, 8
    reps = {k: rng.normal(size=(n, c, d)) for k in ("f", "v", "u")}
    targets = reps["v"][:, 0] @ rng.normal(size=(d, 2))
    fit, test = np.arange(300), np.arange(300, n)
    rows = probe.probe_rows(reps, targets, fit, test, ["scene", "tool"], 1e-3)
    names = [r["name"] for r in rows]
    assert names == ["scene features", "tool features", "scene shared", "tool shared",
                     "scene private", "tool private", "shared, mean over cameras"]  # fmt: skip
    r2 = {r["name"]: np.mean(r["r2"]) for r in rows}
    assert r2["scene shared"] > 0.99
    assert all(r2[k] < 0.1 for k in ("tool shared", "scene private", "tool features"))
    assert 0.2 < r2["shared, mean over cameras"] < 0.99  # half of the mean is the signal


def test_cosine_geometry_by_hand_and_against_pairwise_loops():
    # 2 states x 2 cameras in 2-d. Camera 0 points along x at both states; camera 1 along
    # y at state 0 and along x (scaled: the norm must not matter) at state 1.
    x = np.array([[[1.0, 0.0], [0.0, 2.0]], [[3.0, 0.0], [0.5, 0.0]]])
    g = probe.cosine_geometry(x)
    # Same state, other camera: cos 0 at state 0, cos 1 at state 1.
    assert g["cross_camera"] == pytest.approx(0.5)
    # Same camera, other state: camera 0 keeps its direction (1), camera 1 turns by 90 deg (0).
    np.testing.assert_allclose(g["cross_state"], [1.0, 0.0], atol=1e-12)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(7, 3, 5))
    z = x / np.linalg.norm(x, axis=-1, keepdims=True)
    g = probe.cosine_geometry(x)
    cross_camera = np.mean([z[n, a] @ z[n, b] for n in range(7)
                            for a in range(3) for b in range(3) if a != b])  # fmt: skip
    cross_state = [np.mean([z[i, c] @ z[j, c] for i in range(7) for j in range(7) if i != j])
                   for c in range(3)]  # fmt: skip
    assert g["cross_camera"] == pytest.approx(cross_camera, abs=1e-12)
    np.testing.assert_allclose(g["cross_state"], cross_state, atol=1e-12)
    assert probe.cosine_geometry(x[:, :1])["cross_camera"] is None
    with pytest.raises(ValueError, match="at least 2 states"):
        probe.cosine_geometry(x[:1])


@pytest.mark.slow
def test_probe_cli_on_the_smoke_run(trained_run, compilation_cache, tmp_path):
    tmp, run_dir = trained_run
    cfg = probe.ProbeConfig(run_dir=run_dir, out=tmp_path, states=60, chunk=32)
    with compilation_cache(tmp / "cache"):
        result = probe.probe(cfg)
    assert json.loads((tmp_path / "probe.json").read_text()) == result
    assert (tmp_path / "probe.png").stat().st_size > 0
    assert result["fit_states"] == 48 and result["test_states"] == 12
    # Push-T's qpos: the agent's two slides and the block's x, y and angle (its cos and
    # sin: the hinge has no limits), all moving.
    assert result["targets"] == ["block_x", "block_y", "block_yaw cos", "block_yaw sin",
                                 "tool_x", "tool_y"]  # fmt: skip
    assert [r["name"] for r in result["rows"]] == ["scene features", "tool features"]
    for row in result["rows"]:
        assert len(row["r2"]) == 6 and all(np.isfinite(row["r2"])) and max(row["r2"]) <= 1.0
    table = (tmp_path / "probe.md").read_text().splitlines()
    assert table[4].startswith("| representation | dim | ") and table[4].endswith(" | mean |")
    assert result["cameras"] == ["scene", "tool"] and set(result["geometry"]) == {"features"}
    g = result["geometry"]["features"]
    assert -1.0 <= g["cross_camera"] <= 1.0 and len(g["cross_state"]) == 2
    assert "| features | " in table[-1]
    with pytest.raises(ValueError, match="was not trained on 'close_box'"):
        probe.probe(probe.ProbeConfig(run_dir=run_dir, out=tmp_path, task="close_box"))
    with pytest.raises(ValueError, match="--states"):
        probe.probe(probe.ProbeConfig(run_dir=run_dir, states=3))


def test_representations_of_a_disentangled_policy_are_its_encoder_and_head_outputs():
    import jax

    from eval import inspect
    from mjxrobust.agents import imitation as im

    config = im.tiny_config("beso", representation="disentangled", proprio_dim=0)
    params = im.init(config, jax.random.key(0)).params
    size, c = config.image_size, config.num_cams
    rgb = jax.random.randint(jax.random.key(1), (3, c, size, size, 3), 0, 256).astype("uint8")
    reps = probe.representations(config, params, rgb)
    assert set(reps) == {"f", "v", "u"}
    assert reps["f"].shape == (3, c, config.encoder.feature_dim)
    assert reps["v"].shape == reps["u"].shape == (3, c, config.representation.disent_dim)
    v, u = inspect.shared_private_embeddings(config, params, rgb)
    np.testing.assert_array_equal(reps["v"], v)
    np.testing.assert_array_equal(reps["u"], u)
    plain = im.tiny_config("beso", proprio_dim=0)
    assert set(probe.representations(plain, im.init(plain, jax.random.key(0)).params, rgb)) == {"f"}
