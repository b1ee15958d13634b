"""Shared test setup. MuJoCo chooses its OpenGL backend when first imported, and test modules import it in
collection order: pick a headless backend (EGL, else OSMesa) before any of them does. Likewise Triton's
interpreter on a machine without CUDA.

`--check` widens the sweeps over the shipped data (every built-in episode) from their first scenes to
all of it; CI runs it once (.ci/run)."""

import os
import shutil
import signal
import tempfile
from collections.abc import Callable, Sequence

import pytest
import torch

from locomotion.gl import configure_gl

#: the episodes a sweep over shipped data takes without --check: the first two scenes of a split
SWEEP_EPISODES = 20
#: marks a LEGNAV_CACHE that a test process made (a worker inheriting it makes its own)
_OWN_CACHE_ENV = "LEGNAV_TEST_CACHE"
_OWN = "unset"
_CACHE = pytest.StashKey[tuple[str, dict]]()

# Without a GPU, our Triton kernels (vla_bridge/compress/kernels.py) run in Triton's CPU interpreter,
# which is chosen when they are defined: before any test module imports them. They are loaded here, before
# any test opens a GL context: Triton's bundled LLVM crashes a process where Mesa's llvmpipe already has one.
if not torch.cuda.is_available():
    os.environ.setdefault("TRITON_INTERPRET", "1")
    import vla_bridge.compress.kernels  # noqa: E402, F401

configure_gl()

# A shell starts background jobs with SIGINT ignored, and the commands the tests start would inherit that:
# the tests that send Ctrl-C to them need it to work however pytest itself was started.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

# pytest-xdist's workers share the cores: each gets its share of PyTorch's threads, not all of them.
_WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
if _WORKERS > 1:
    torch.set_num_threads(max(1, (os.cpu_count() or 1) // _WORKERS))


#: the test files that take longest (pytest --durations=0 on 2 cores, 2026-12-24: 141 s down to 20 s), in
#: that order. pytest-xdist (--dist loadfile --no-loadscope-reorder, as the Makefile runs it) hands out
#: whole files in collection order, so these go first and the short ones fill in around them
LONGEST_FILES = (
    "test_docs.py",
    "test_navsim_ray_cluster.py",
    "test_bench_entry_points.py",
    "test_navsim_navigator_server.py",
    "test_train_pathways.py",
    "test_service_api.py",
    "test_service_runs.py",
    "test_navsim_runner.py",
    "test_train_training.py",
    "test_navsim_cli.py",
    "test_bridge_hf_families.py",
    "test_bridge_oracle.py",
)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The longest files first (LONGEST_FILES), every file's tests kept together and in order."""
    rank = {name: i for i, name in enumerate(LONGEST_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--check", action="store_true", help="sweep every shipped episode (default: the first scenes)"
    )


def pytest_configure(config: pytest.Config) -> None:
    """One scene cache per test process unless the user set LEGNAV_CACHE: parallel workers (pytest-xdist,
    which inherit the controller's environment) and other runs on the machine then never write the same
    cached scene at once."""
    if os.environ.get("LEGNAV_CACHE", _OWN) != os.environ.get(_OWN_CACHE_ENV, _OWN):
        return  # the user's own cache
    previous = {k: os.environ.get(k) for k in ("LEGNAV_CACHE", _OWN_CACHE_ENV)}
    cache = tempfile.mkdtemp(prefix="legnav-test-cache-")
    os.environ["LEGNAV_CACHE"] = os.environ[_OWN_CACHE_ENV] = cache
    config.stash[_CACHE] = (cache, previous)


def pytest_unconfigure(config: pytest.Config) -> None:
    cache, previous = config.stash.get(_CACHE, (None, {}))
    if cache is not None:
        shutil.rmtree(cache, ignore_errors=True)
    for key, value in previous.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


@pytest.fixture
def sweep(request: pytest.FixtureRequest) -> Callable[[Sequence], Sequence]:
    """What a sweep over shipped episodes covers: all of them with --check, else the first ones."""
    full = request.config.getoption("--check")
    return lambda episodes: episodes if full else episodes[:SWEEP_EPISODES]
