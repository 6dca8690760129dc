"""Tests for the on-disk demonstration store (mjxrobust.data.store)."""

from __future__ import annotations

import datetime
import json
import pathlib

import jax.numpy as jnp
import numpy as np
import pytest

import mjxrobust
from mjxrobust.data import (
    STORE_VERSION,
    DemoStore,
    StoreError,
    StoreWriter,
    load_store,
    save_store,
)

ENV = "pusht"
T = 5


def make_batch(seed: int, num_episodes: int) -> tuple[dict, dict]:
    """A small batch with several dtypes, nested keys, uint8 frames and bool flags."""
    rng = np.random.default_rng(seed)
    e = num_episodes
    steps = {
        "qpos": rng.normal(size=(e, T, 7)).astype(np.float32),
        "qvel": rng.normal(size=(e, T, 6)),  # float64
        "action": rng.normal(size=(e, T, 2)).astype(np.float32),
        "obs": {
            "proprio": rng.normal(size=(e, T, 3)).astype(np.float32),
            "rgb": rng.integers(0, 256, size=(e, T, 2, 8, 8, 3), dtype=np.uint8),
        },
    }
    episodes = {
        "success": rng.random(e) > 0.5,
        "length": rng.integers(1, T + 1, size=e).astype(np.int64),
        "variation": {
            "table_rgb": rng.random((e, 3)).astype(np.float32),
            "mask": rng.integers(0, 2, size=(e, 2), dtype=np.int32),
        },
    }
    return steps, episodes


def flat_items(tree: dict, prefix: str = "") -> dict[str, np.ndarray]:
    """Flattens a nested dict to {"a/b": leaf} for comparisons."""
    out = {}
    for k, v in tree.items():
        if isinstance(v, dict):
            out.update(flat_items(v, f"{prefix}{k}/"))
        else:
            out[f"{prefix}{k}"] = v
    return out


def assert_trees_equal(got: dict, want: dict) -> None:
    got, want = flat_items(got), flat_items(want)
    assert sorted(got) == sorted(want)
    for key in want:
        assert np.asarray(got[key]).dtype == np.asarray(want[key]).dtype, key
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)


@pytest.fixture
def store_path(tmp_path: pathlib.Path) -> pathlib.Path:
    """A saved 4-episode store."""
    steps, episodes = make_batch(0, 4)
    return save_store(tmp_path / "demos", ENV, steps, episodes, config={"seed": 0})


def edit_manifest(path: pathlib.Path, fn) -> None:
    manifest = json.loads((path / "manifest.json").read_text())
    fn(manifest)
    (path / "manifest.json").write_text(json.dumps(manifest))


def file_of(path: pathlib.Path, key: str) -> pathlib.Path:
    manifest = json.loads((path / "manifest.json").read_text())
    return path / manifest["arrays"][key]["file"]


# --------------------------------------------------------------------------- #
# Round trips                                                                 #
# --------------------------------------------------------------------------- #


def test_round_trip_arrays_and_manifest(tmp_path):
    steps, episodes = make_batch(0, 4)
    config = {"seed": 3, "expert": {"gain": 0.5, "names": ["a", "b"]}, "tuple": (1, 2)}
    out = save_store(tmp_path / "demos", ENV, steps, episodes, config=config)
    assert out == tmp_path / "demos"

    store = load_store(out, env_name=ENV, mmap=False)
    assert isinstance(store, DemoStore)
    assert_trees_equal(store.steps, steps)
    assert_trees_equal(store.episodes, episodes)
    assert (store.num_episodes, store.num_steps, store.env_name) == (4, T, ENV)

    m = store.manifest
    assert m["version"] == STORE_VERSION == 1
    assert m["env_name"] == ENV
    assert m["mjxrobust_version"] == mjxrobust.__version__
    assert (m["num_episodes"], m["num_steps"]) == (4, T)
    assert m["config"] == {"seed": 3, "expert": {"gain": 0.5, "names": ["a", "b"]}, "tuple": [1, 2]}
    created = datetime.datetime.fromisoformat(m["created"])
    assert abs(datetime.datetime.now(datetime.UTC) - created) < datetime.timedelta(minutes=5)
    assert m["arrays"]["steps/obs/rgb"] == {
        "file": "steps.obs.rgb.npy",
        "dtype": "|u1",
        "shape": [4, T, 2, 8, 8, 3],
    }
    assert m["arrays"]["episodes/variation/table_rgb"]["shape"] == [4, 3]
    assert m["arrays"]["episodes/success"]["dtype"] == "|b1"
    for entry in m["arrays"].values():
        assert "/" not in entry["file"] and (out / entry["file"]).is_file()
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["manifest.json"] + [e["file"] for e in m["arrays"].values()]
    )


def test_clashing_keys_get_distinct_files(tmp_path):
    steps = {"a.b": np.zeros((1, 2)), "a": {"b": np.ones((1, 2))}}
    path = save_store(tmp_path / "s", ENV, steps, {})
    store = load_store(path)
    files = {e["file"] for e in store.manifest["arrays"].values()}
    assert len(files) == 2
    np.testing.assert_array_equal(store.steps["a.b"], 0.0)
    np.testing.assert_array_equal(store.steps["a"]["b"], 1.0)


def test_incremental_writer_equals_one_shot(tmp_path):
    batches = [make_batch(seed, n) for seed, n in [(1, 2), (2, 3), (3, 1)]]
    with StoreWriter(tmp_path / "inc", ENV, config={"seed": 1}) as writer:
        for i, (steps, episodes) in enumerate(batches):
            if i == 1:  # jax arrays are accepted too
                steps = {**steps, "qpos": jnp.asarray(steps["qpos"])}
            writer.append(steps, episodes)
        assert writer.num_episodes == 6
    assert not (tmp_path / "inc.tmp").exists()

    def cat(*trees):
        if isinstance(trees[0], dict):
            return {k: cat(*(t[k] for t in trees)) for k in trees[0]}
        return np.concatenate(trees)

    steps = cat(*(b[0] for b in batches))
    episodes = cat(*(b[1] for b in batches))
    save_store(tmp_path / "one", ENV, steps, episodes, config={"seed": 1})

    inc, one = load_store(tmp_path / "inc"), load_store(tmp_path / "one")
    assert_trees_equal(inc.steps, one.steps)
    assert_trees_equal(inc.episodes, one.episodes)
    assert_trees_equal(inc.steps, steps)
    drop = lambda m: {k: v for k, v in m.items() if k != "created"}  # noqa: E731
    assert drop(inc.manifest) == drop(one.manifest)
    assert inc.num_episodes == 6
    assert sorted(p.name for p in (tmp_path / "inc").iterdir()) == sorted(
        p.name for p in (tmp_path / "one").iterdir()
    )


def test_mmap_load_maps_big_arrays(store_path):
    steps, _ = make_batch(0, 4)
    store = load_store(store_path, mmap=True)
    rgb = store.steps["obs"]["rgb"]
    assert isinstance(rgb, np.memmap) or isinstance(rgb.base, np.memmap)
    assert not rgb.flags.writeable
    np.testing.assert_array_equal(rgb, steps["obs"]["rgb"])
    in_memory = load_store(store_path, mmap=False).steps["obs"]["rgb"]
    assert not isinstance(in_memory, np.memmap) and not isinstance(in_memory.base, np.memmap)


def test_keys_and_select(store_path):
    steps, episodes = make_batch(0, 4)
    store = load_store(store_path, keys=["steps/qpos", "episodes/variation"])
    assert flat_items(store.steps).keys() == {"qpos"}
    assert flat_items(store.episodes).keys() == {"variation/table_rgb", "variation/mask"}
    with pytest.raises(StoreError, match="steps/nope"):
        load_store(store_path, keys=["steps/nope"])

    sub = load_store(store_path).select([3, 1])
    assert sub.num_episodes == 2 and sub.manifest["arrays"]["steps/qpos"]["shape"][0] == 2
    np.testing.assert_array_equal(sub.steps["qpos"], steps["qpos"][[3, 1]])
    np.testing.assert_array_equal(sub.episodes["success"], episodes["success"][[3, 1]])
    assert load_store(store_path).select(slice(1, 3)).num_episodes == 2
    assert load_store(store_path).select(2).steps["obs"]["rgb"].shape == (1, T, 2, 8, 8, 3)
    with pytest.raises(IndexError, match="4 episodes"):
        load_store(store_path).select([7])


# --------------------------------------------------------------------------- #
# Atomicity                                                                   #
# --------------------------------------------------------------------------- #


def test_exception_in_writer_leaves_no_store(tmp_path):
    path = tmp_path / "demos"
    with pytest.raises(RuntimeError, match="collector crashed"):
        with StoreWriter(path, ENV) as writer:
            writer.append(*make_batch(0, 2))
            assert (tmp_path / "demos.tmp").is_dir()
            raise RuntimeError("collector crashed")
    assert not path.exists()
    assert not (tmp_path / "demos.tmp").exists()


def test_failed_overwrite_keeps_old_store(store_path):
    with pytest.raises(RuntimeError):
        with StoreWriter(store_path, ENV, overwrite=True) as writer:
            writer.append(*make_batch(9, 1))
            raise RuntimeError("collector crashed")
    assert load_store(store_path).num_episodes == 4


def test_store_without_manifest_fails(store_path):
    (store_path / "manifest.json").unlink()
    with pytest.raises(StoreError, match="manifest.json"):
        load_store(store_path)


def test_unclosed_writer_is_not_a_store(tmp_path):
    writer = StoreWriter(tmp_path / "demos", ENV)
    writer.append(*make_batch(0, 2))
    with pytest.raises(StoreError, match="demos"):
        load_store(tmp_path / "demos")
    writer.abort()
    assert not (tmp_path / "demos.tmp").exists()


def test_stale_tmp_from_crashed_writer_is_replaced(tmp_path):
    crashed = StoreWriter(tmp_path / "demos", ENV)
    crashed.append(*make_batch(0, 2))  # never closed: simulates a killed process
    crashed._lock.release()  # the kernel drops a killed process's lock
    save_store(tmp_path / "demos", ENV, *make_batch(1, 3))
    assert load_store(tmp_path / "demos").num_episodes == 3


def test_close_without_append_fails(tmp_path):
    with pytest.raises(StoreError, match="append"):
        with StoreWriter(tmp_path / "demos", ENV):
            pass
    assert not (tmp_path / "demos").exists() and not (tmp_path / "demos.tmp").exists()


# --------------------------------------------------------------------------- #
# Validation on load                                                          #
# --------------------------------------------------------------------------- #


def test_wrong_version_fails(store_path):
    edit_manifest(store_path, lambda m: m.update(version=2))
    with pytest.raises(StoreError, match="expected version 1, found 2.*newer mjxrobust"):
        load_store(store_path)


def test_bad_json_manifest_fails(store_path):
    (store_path / "manifest.json").write_text("{not json")
    with pytest.raises(StoreError, match="not valid JSON"):
        load_store(store_path)


def test_missing_npy_fails(store_path):
    file_of(store_path, "steps/qvel").unlink()
    with pytest.raises(StoreError, match=r"steps/qvel: file steps\.qvel\.npy .* missing"):
        load_store(store_path)


def test_shape_mismatch_fails(store_path):
    np.save(file_of(store_path, "steps/qpos"), np.zeros((4, T, 8), np.float32))
    with pytest.raises(StoreError, match=r"steps/qpos.*shape \[4, 5, 8\].*\[4, 5, 7\]"):
        load_store(store_path)


def test_dtype_mismatch_fails(store_path):
    np.save(file_of(store_path, "steps/obs/rgb"), np.zeros((4, T, 2, 8, 8, 3), np.int16))
    with pytest.raises(StoreError, match=r"steps/obs/rgb.*dtype int16.*uint8"):
        load_store(store_path)


def test_truncated_file_fails(store_path):
    file = file_of(store_path, "steps/obs/rgb")
    file.write_bytes(file.read_bytes()[:-10])
    with pytest.raises(StoreError, match=r"steps/obs/rgb.*truncated"):
        load_store(store_path)


def test_inconsistent_leading_dims_on_disk_fail(store_path):
    np.save(file_of(store_path, "episodes/success"), np.zeros(5, bool))
    edit_manifest(store_path, lambda m: m["arrays"]["episodes/success"].update(shape=[5]))
    with pytest.raises(StoreError, match=r"episodes/success.*\[5\].*\[4\]"):
        load_store(store_path)


def test_env_name_mismatch_fails(store_path):
    assert load_store(store_path, env_name=ENV).env_name == ENV
    with pytest.raises(StoreError, match="'pusht'.*'insertion'"):
        load_store(store_path, env_name="insertion")


class _Boom:
    """Unpickling this appends to UNPICKLED: a loader that unpickles is caught."""

    def __reduce__(self):
        return (UNPICKLED.append, ("unpickled",))


UNPICKLED: list[str] = []


def test_pickled_object_array_is_refused(store_path):
    payload = np.empty(4, dtype=object)
    payload[:] = [_Boom() for _ in range(4)]
    np.save(file_of(store_path, "episodes/success"), payload, allow_pickle=True)
    with pytest.raises(StoreError, match=r"episodes/success.*pickled"):
        load_store(store_path, mmap=False)
    # Even a manifest that claims an object dtype is refused before any file is read.
    edit_manifest(store_path, lambda m: m["arrays"]["episodes/success"].update(dtype="|O"))
    with pytest.raises(StoreError, match=r"episodes/success.*never unpickled"):
        load_store(store_path, mmap=False)
    assert UNPICKLED == []


# --------------------------------------------------------------------------- #
# Validation on write                                                         #
# --------------------------------------------------------------------------- #


def test_append_inconsistent_leading_dims_fails(tmp_path):
    steps, episodes = make_batch(0, 2)
    with StoreWriter(tmp_path / "demos", ENV) as writer:
        bad = {**steps, "qvel": np.zeros((3, T, 6))}
        with pytest.raises(StoreError, match=r"steps/qvel: leading dims \(3, 5\)"):
            writer.append(bad, episodes)
        with pytest.raises(StoreError, match=r"episodes/length: leading dim \(3,\)"):
            writer.append(steps, {**episodes, "length": np.zeros(3, np.int64)})
        writer.append(steps, episodes)  # the writer survives rejected batches
        with pytest.raises(StoreError, match=r"steps/action: shape \(2, 5, 3\)"):
            writer.append({**steps, "action": np.zeros((2, T, 3), np.float32)}, episodes)
        longer = {**steps, "qpos": np.zeros((2, T + 1, 7), np.float32)}
        with pytest.raises(StoreError, match=r"steps/\w+: leading dims \(2, 5\) differ"):
            writer.append(longer, episodes)  # T differs within the batch
        shorter = make_batch(1, 2)[0]
        shorter = {**shorter, "obs": dict(shorter["obs"])}
        for tree in (shorter, shorter["obs"]):
            for k, v in tree.items():
                if not isinstance(v, dict):
                    tree[k] = v[:, : T - 1]
        with pytest.raises(StoreError, match=r"steps/qpos: shape \(2, 4, 7\).*\[E_b, \*\[5, 7\]\]"):
            writer.append(shorter, episodes)  # T differs from the earlier batches
        with pytest.raises(StoreError, match=r"episodes/length: dtype int32.*int64"):
            writer.append(steps, {**episodes, "length": episodes["length"].astype(np.int32)})
        with pytest.raises(StoreError, match=r"missing \['episodes/success'\]"):
            writer.append(steps, {k: v for k, v in episodes.items() if k != "success"})
    assert load_store(tmp_path / "demos").num_episodes == 2


def test_unstorable_leaves_fail(tmp_path):
    steps, episodes = make_batch(0, 2)
    with StoreWriter(tmp_path / "demos", ENV) as writer:
        with pytest.raises(StoreError, match=r"steps/name: dtype <U1"):
            writer.append({**steps, "name": np.array([["a"] * T] * 2)}, episodes)
        writer.append(steps, episodes)


def test_refuses_to_overwrite_without_flag(store_path):
    with pytest.raises(StoreError, match="overwrite=True"):
        save_store(store_path, ENV, *make_batch(1, 2))
    assert load_store(store_path).num_episodes == 4
    save_store(store_path, ENV, *make_batch(1, 2), overwrite=True)
    assert load_store(store_path).num_episodes == 2
    assert not any(p.name.startswith("demos.") for p in store_path.parent.iterdir())


def test_refuses_to_replace_non_store_directory(tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep me")
    with pytest.raises(StoreError, match="not a demonstration store"):
        StoreWriter(tmp_path / "mine", ENV, overwrite=True)
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep me"


def test_config_must_be_json(tmp_path):
    with pytest.raises(StoreError, match=r"config\['optim'\]\['lr'\].*numpy.float32"):
        StoreWriter(tmp_path / "demos", ENV, config={"optim": {"lr": np.float32(1e-3)}})
    assert not (tmp_path / "demos.tmp").exists()
