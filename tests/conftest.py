"""Fixtures shared by test modules: one smoke-trained imitation run per test session."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys

import pytest

import mjxrobust  # noqa: F401  (its XLA:CPU defaults must precede any test's first computation)


@contextlib.contextmanager
def _persistent_compilation_cache(path):
    import jax
    from jax.experimental.compilation_cache import compilation_cache

    before = jax.config.jax_compilation_cache_dir
    compilation_cache.set_cache_dir(str(path))
    compilation_cache.reset_cache()
    try:
        yield
    finally:
        compilation_cache.set_cache_dir(before)
        compilation_cache.reset_cache()


@pytest.fixture(scope="session")
def compilation_cache():
    """``with compilation_cache(path):`` this process's persistent XLA compilation cache in
    ``path`` (the previous setting after): in-process launcher runs load the programs that
    earlier runs, in this process or in a subprocess, compiled into ``path``."""
    return _persistent_compilation_cache


@pytest.fixture(scope="session")
def trained_run(tmp_path_factory):
    """A smoke-preset run (beso, two 16 px cameras, CNN + spatial softmax) on 3 short demos,
    trained once for the evaluation and inspection tests (about a minute on a CPU).

    Returns ``(tmp, run_dir)``; ``tmp / "cache"`` holds a persistent XLA compilation cache
    that later CLI runs of the tests reuse.
    """
    tmp = tmp_path_factory.mktemp("trained")
    demos, run_dir = tmp / "demos", tmp / "runs" / "smoke"
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=str(tmp / "cache"))
    for args in (
        ["train.collect", "--episodes", "3", "--steps", "24", "--resolution", "16",
         "--views", "0", "--out", str(demos)],
        ["train.imitation", "smoke", "--run-dir", str(run_dir), "--data.demos", str(demos),
         "--data.num-demos", "3", "--eval.episodes", "0"],
    ):  # fmt: skip
        proc = subprocess.run(
            [sys.executable, "-m", *args], capture_output=True, text=True, env=env
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
    return tmp, run_dir


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (``--dist loadgroup``) keep each module on one worker, so its
    module fixtures (and their compiles) run once, and put every module that uses the
    session's ``trained_run`` on the same worker, so that run is trained once."""
    shared = {item.module.__name__ for item in items if "trained_run" in item.fixturenames}
    for item in items:
        name = item.module.__name__
        item.add_marker(pytest.mark.xdist_group("trained_run" if name in shared else name))
