"""Every registered env's observation and action contract (``envs.contract``)."""

import json

import jax
import numpy as np
import pytest

from envs import contract, registry
from eval import contract as contract_cli

# One env of each family (``contract.FIELDS``): its step is traced on a batch of two.
FAMILY_ENVS = {"pusht": "pusht", "insertion": "insertion", "tabletop": "slide_block_to_target"}


@pytest.fixture(scope="module")
def contracts():
    return {}


def _contract(contracts, name):
    if name not in contracts:
        contracts[name] = contract.contract(name)
    return contracts[name]


@pytest.mark.parametrize("name", registry.names())
def test_every_env_states_every_key_it_returns(contracts, name):
    """Every registered env, built and its contract checked as data (the reset traced
    abstractly: nothing is compiled or simulated)."""
    c = _contract(contracts, name)
    env = registry.make(name)
    # The traced reset's shapes against the env's own declared sizes.
    assert {k: tuple(v["shape"]) for k, v in c["observation"].items()} == {
        k: tuple(v) for k, v in env.observation_size.items()
    }
    assert c["env"] == name and c["family"] == contract.family(env) in contract.FIELDS
    assert c["action"]["shape"] == [env.action_size] and c["action"]["dtype"] == "float32"
    lo, hi = c["action"]["range"]
    assert lo < hi and c["action"]["units"] and c["action"]["frame"]
    for key, field in c["observation"].items():
        assert field["units"] and field["layout"], key
    if "rgb" in c["observation"]:
        rgb = c["observation"]["rgb"]
        assert rgb["dtype"] == "uint8" and rgb["shape"][-1] == 3
        assert rgb["shape"][0] == len(c["cameras"]) > 0
    else:
        assert c["cameras"] == []
    assert c["control_hz"] > 0 and c["reset"]
    assert c["control_hz"] == pytest.approx(1.0 / env.config.control_dt)
    json.dumps(c)  # JSON-ready, as eval.contract writes it


def test_every_family_is_covered_by_a_traced_step():
    families = {contract.family(registry.make(n)) for n in FAMILY_ENVS.values()}
    assert families == set(contract.FIELDS) == set(FAMILY_ENVS)


@pytest.mark.parametrize("family", sorted(FAMILY_ENVS))
def test_a_batched_step_returns_what_the_contract_states(contracts, family):
    """One step of a batch of two envs of each family, traced (``jax.eval_shape``): an
    action of the contract's shape and dtype is taken, and the step's observation has
    the contract's keys, shapes (after the batch axis) and dtypes, as the reset's has;
    reward and done are one per env."""
    name = FAMILY_ENVS[family]
    c = _contract(contracts, name)
    env = registry.make(name)
    keys = jax.random.split(jax.random.key(0), 2)
    state = jax.eval_shape(jax.vmap(env.reset), keys)
    action = jax.ShapeDtypeStruct((2, *c["action"]["shape"]), np.dtype(c["action"]["dtype"]))
    after = jax.eval_shape(jax.vmap(env.step), state, action)
    stated = {k: ((2, *v["shape"]), v["dtype"]) for k, v in c["observation"].items()}
    for s in (state, after):
        assert {k: (tuple(v.shape), str(v.dtype)) for k, v in s.obs.items()} == stated
    assert after.reward.shape == after.done.shape == (2,)


def test_contract_follows_the_config(contracts):
    c = contract.contract("pusht", render=False, obs_mode="state")
    assert "rgb" not in c["observation"] and c["cameras"] == []
    assert c["observation"]["proprio"]["shape"] == [6]
    assert _contract(contracts, "pusht")["observation"]["rgb"]["shape"] == [2, 96, 96, 3]
    assert _contract(contracts, "insertion")["observation"]["force"]["units"] == "N and N m"


def test_cli_writes_json_and_markdown_and_names_bad_envs(tmp_path, capsys):
    out, md = tmp_path / "c.json", tmp_path / "c.md"
    contract_cli.main(["--env", "pusht", "insertion", "--out", str(out), "--markdown", str(md)])
    data = json.loads(out.read_text())
    assert [c["env"] for c in data] == ["pusht", "insertion"]
    assert data[0]["presets"]["pusht-beso-image"]["actions_per_call"] == 4
    assert data[1]["presets"]["insertion-sac"]["actions_per_call"] == 1
    assert "### `pusht` (pusht, 10 Hz, 300 steps)" in md.read_text()
    with pytest.raises(SystemExit, match="unknown env 'nope'"):
        contract_cli.main(["--env", "nope"])
