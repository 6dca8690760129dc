"""The XLA:CPU defaults that mjxrobust sets on import (mjxrobust.xla_flags)."""

import os
import subprocess
import sys

import pytest

from mjxrobust import xla_flags


@pytest.fixture
def cpu_jaxlib(monkeypatch):
    """A tested jaxlib and no accelerator plugin, whatever this machine has."""
    monkeypatch.setattr(xla_flags, "_version", lambda dist: xla_flags.TESTED_JAXLIB[0])
    monkeypatch.setattr(xla_flags, "_has_accelerator_plugin", lambda: False)


def test_flag_appended_to_existing_flags(cpu_jaxlib):
    env = {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    assert xla_flags.apply_cpu_defaults(env)
    assert env["XLA_FLAGS"] == "--xla_force_host_platform_device_count=2 " + xla_flags.FLAG
    env = {}
    assert xla_flags.apply_cpu_defaults(env)
    assert env["XLA_FLAGS"] == xla_flags.FLAG


@pytest.mark.parametrize(
    "env",
    [
        {"XLA_FLAGS": "--xla_cpu_use_fusion_emitters=true"},  # the user's choice wins
        {"MJXROBUST_XLA_DEFAULTS": "0"},
    ],
)
def test_user_settings_left_alone(cpu_jaxlib, env):
    before = dict(env)
    assert not xla_flags.apply_cpu_defaults(env)
    assert env == before


def test_accelerator_hosts_and_untested_jaxlib_left_alone(monkeypatch):
    monkeypatch.setattr(xla_flags, "_version", lambda dist: xla_flags.TESTED_JAXLIB[0])
    monkeypatch.setattr(xla_flags, "_has_accelerator_plugin", lambda: True)
    assert not xla_flags.apply_cpu_defaults({})
    monkeypatch.setattr(xla_flags, "_has_accelerator_plugin", lambda: False)
    for version in ((0, 9), xla_flags.TESTED_JAXLIB[1], None):
        monkeypatch.setattr(xla_flags, "_version", lambda dist, v=version: v)
        assert not xla_flags.apply_cpu_defaults({})


def test_import_sets_flag_before_jax_runs():
    """A fresh interpreter: importing mjxrobust puts the flag in the environment that
    the CPU backend is then created with (where this jaxlib is in the tested window)."""
    code = (
        "import os, mjxrobust, jax.numpy as jnp; from mjxrobust import xla_flags;"
        "jnp.zeros(1).block_until_ready();"
        "print(xla_flags.FLAG in os.environ.get('XLA_FLAGS', ''))"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "MJXROBUST_XLA_DEFAULTS")}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    expected = xla_flags.cpu_defaults_apply(env)
    assert out.stdout.strip().splitlines()[-1] == str(expected)
