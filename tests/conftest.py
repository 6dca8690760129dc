"""Fixtures shared by test modules: one smoke-trained imitation run per test session."""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import sys
import tempfile

import pytest

import mjxrobust  # noqa: F401  (its XLA:CPU defaults must precede any test's first computation)


def _share_compilation_cache() -> str | None:
    """One persistent XLA compilation cache for the whole test run: the xdist workers and
    every launcher subprocess they start inherit the variable set here (the controller
    imports this file before it starts the workers), so they load the programs another
    test already compiled (the same train step in a resumed run, the same env step in
    several CLI runs) instead of compiling them again. A user's own
    ``JAX_COMPILATION_CACHE_DIR`` wins. Returns the directory this process created, if
    any, for ``pytest_unconfigure`` to remove."""
    import jax

    created = None
    if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
        created = tempfile.mkdtemp(prefix="mjxrobust-tests-xla-cache-")
        os.environ["JAX_COMPILATION_CACHE_DIR"] = created
    jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
    return created


_CREATED_CACHE = _share_compilation_cache()


def _fast_compiling_prng() -> None:
    """The suite runs JAX's non-partitionable threefry PRNG (``jax_threefry_partitionable``
    off), in this process and, through the environment, in the workers and launcher
    subprocesses. With XLA:CPU's fusion emitters off (``mjxrobust.xla_flags``) the
    partitionable threefry compiles slowly: random bits for the 21 kernel shapes of a
    ResNet-18 compile in 31 s against 2.8 s (2-core x86, jaxlib 0.10.2), and the smoke
    preset's train step and rollout compile ~25% faster. Only the random streams differ
    (no test pins a value drawn from one); a user's own setting wins."""
    import jax

    os.environ.setdefault("JAX_THREEFRY_PARTITIONABLE", "0")
    jax.config.update("jax_threefry_partitionable", os.environ["JAX_THREEFRY_PARTITIONABLE"] != "0")


_fast_compiling_prng()


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: an end-to-end test of more than a minute")


def pytest_unconfigure(config):
    """The controller (or a plain run) removes the cache it created once the run ends."""
    if _CREATED_CACHE is not None:
        shutil.rmtree(_CREATED_CACHE, ignore_errors=True)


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


def _smoke_command(tmp) -> tuple[list[str], dict[str, str]]:
    """The ``train.imitation smoke`` command of ``trained_run`` and its environment: the
    preset as it is (collecting its 4 demos, training 40 steps, evaluating 4 episodes),
    with 24-step demos so collecting them takes seconds; CPU, and the compilation cache
    in ``tmp / "cache"``, which later CLI runs of the tests reuse."""
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=str(tmp / "cache"))
    return [sys.executable, "-m", "train.imitation", "smoke", "--run-dir",
            str(tmp / "runs" / "smoke"), "--data.demos", str(tmp / "demos"),
            "--data.collect-steps", "24"], env  # fmt: skip


@pytest.fixture(scope="session")
def smoke_command():
    """``smoke_command(tmp) -> (argv, env)``: ``trained_run``'s command (a re-run resumes)."""
    return _smoke_command


@pytest.fixture(scope="session")
def trained_run(tmp_path_factory):
    """The smoke preset (beso, two 16 px cameras, CNN + spatial softmax) end to end in a
    subprocess, run once for the training, evaluation and inspection tests (about two
    minutes on a CPU): demos collected into ``tmp / "demos"``, the run in
    ``tmp / "runs" / "smoke"`` with its ``eval.json`` and ``report.md``.

    Returns ``(tmp, run_dir)``; the ``smoke_command`` fixture gives the command again.
    """
    tmp = tmp_path_factory.mktemp("trained")
    argv, env = _smoke_command(tmp)
    proc = subprocess.run(argv, capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return tmp, tmp / "runs" / "smoke"


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (``--dist loadgroup``) keep each module on one worker, so its
    module fixtures (and their compiles) run once, and put every module that uses the
    session's ``trained_run`` on the same worker, so that run is trained once."""
    shared = {item.module.__name__ for item in items if "trained_run" in item.fixturenames}
    for item in items:
        name = item.module.__name__
        item.add_marker(pytest.mark.xdist_group("trained_run" if name in shared else name))


@pytest.fixture(scope="session")
def smoke_demos(tmp_path_factory):
    """Three 24-step Push-T expert demos at 16 px, collected once per test process; the
    tests that train on them only read them."""
    from lab import collect as collect_lib

    out = tmp_path_factory.mktemp("smoke-demos") / "pusht"
    collect_lib.collect(
        collect_lib.CollectConfig(episodes=3, steps=24, out=out, views=0, resolution=16),
        progress=False,
    )
    return out
