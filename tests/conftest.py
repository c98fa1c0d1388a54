"""Fixtures and hooks only: one JAX compilation cache for the whole run, the data loader fixture,
the test order. Paths, clip lists and ``data_file`` live in ``helpers.py``."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from helpers import ROOT, load_clip

from jaxmoc.cache import enable_compilation_cache

enable_compilation_cache(Path(os.environ.get("JAXMOC_CACHE", ROOT / ".jax_cache")))


@pytest.fixture(scope="session")
def load_data():
    """``load_data("bvh/x.bvh")`` or ``load_data("asfamc/x.amc", "asfamc/x.asf")``, cached per run."""
    return load_clip


#: The longest test files (measured), started first. The research notebook (the longest test)
#: follows the research tests, whose executables it finds in the persistent compilation cache;
#: the other notebooks run last, once the tests have filled the cache with what they use.
FIRST = ["test_research.py", "03_research", "test_bounded.py", "test_batch.py", "test_codec.py", "test_api.py",
         "test_rate.py", "test_cli.py"]
#: Test files that run on one worker, by group name (they share in-memory executables). The
#: research notebook runs after the research tests on their worker, so that it finds their
#: gradient program in the executable store (with only the compilation cache warm, its first
#: call spent 13 s tracing the solve and its adjoint).
SHARED_WORKER = {"test_codec.py": "codec", "test_api.py": "codec", "test_rate.py": "codec",
                 "test_research.py": "research", "03_research": "research",
                 # the batch tests encode the walk and the run as the bounded families do, and decode the
                 # version-1 PGA/IK fixture: on one worker they find those programs in memory
                 "test_bounded.py": "bounded", "test_batch.py": "bounded"}


def pytest_collection_modifyitems(config, items):
    """The notebooks run last, and with pytest-xdist each test file stays on one worker.

    Under ``-n 2 --dist loadgroup`` a module's fixtures (and the executables they compile) are built
    once; files that solve the same IK (:data:`SHARED_WORKER`) share a worker and its in-memory
    executables. The notebooks come last, so they find what the tests compiled in the persistent
    cache.
    """
    # the longest groups first, so that the two workers finish together; the notebooks last in theirs
    def rank(item):
        name = "03_research" if "03_research" in item.nodeid else item.path.name
        last = name == "test_notebooks.py"
        return last, FIRST.index(name) if name in FIRST else len(FIRST)

    items.sort(key=rank)
    if not config.pluginmanager.hasplugin("xdist"):  # its mark is unknown without it
        return
    for item in items:
        name = "03_research" if "03_research" in item.nodeid else item.path.name
        # each other notebook a group of its own: at the end of the run both workers share them
        group = item.nodeid if name == "test_notebooks.py" else SHARED_WORKER.get(name, name)
        item.add_marker(pytest.mark.xdist_group(group))
