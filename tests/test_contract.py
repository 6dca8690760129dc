"""Every registered env's observation and action contract (``envs.contract``)."""

import json

import pytest

from envs import contract, registry
from eval import contract as contract_cli


@pytest.fixture(scope="module")
def contracts():
    return {name: contract.contract(name) for name in registry.names()}


def test_every_env_states_every_key_it_returns(contracts):
    for name, c in contracts.items():
        env = registry.make(name)
        # The traced reset's shapes against the env's own declared sizes.
        assert {k: tuple(v["shape"]) for k, v in c["observation"].items()} == {
            k: tuple(v) for k, v in env.observation_size.items()
        }, name
        assert c["action"]["shape"] == [env.action_size]
        for key, field in c["observation"].items():
            assert field["units"] and field["layout"], (name, key)
        if "rgb" in c["observation"]:
            assert c["observation"]["rgb"]["dtype"] == "uint8"
            assert c["observation"]["rgb"]["shape"][0] == len(c["cameras"])
        assert c["control_hz"] > 0 and c["reset"]


def test_contract_follows_the_config(contracts):
    c = contract.contract("pusht", render=False, obs_mode="state")
    assert "rgb" not in c["observation"] and c["cameras"] == []
    assert c["observation"]["proprio"]["shape"] == [6]
    assert contracts["pusht"]["observation"]["rgb"]["shape"] == [2, 96, 96, 3]
    assert contracts["insertion"]["observation"]["force"]["units"] == "N and N m"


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
