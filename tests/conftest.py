"""Shared fixtures: where the real data lives, and one JAX compilation cache for the whole run."""

from __future__ import annotations

import os
from pathlib import Path

import jax
import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("JAXMOC_DATA", ROOT.parent / "shared" / "data" / "cmu"))

jax.config.update("jax_compilation_cache_dir", str(Path(os.environ.get("JAXMOC_CACHE", ROOT / ".jax_cache"))))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def data_file(relative: str) -> Path:
    """A file of the shared CMU data; missing data fails under CI and skips elsewhere."""
    path = DATA / relative
    if not path.exists():
        message = f"shared data file missing: {path} (set JAXMOC_DATA to the folder holding bvh/, asfamc/, noncmu/)"
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(message)
        pytest.skip(message)
    return path


BVH_FILES = [
    "bvh/131_01_max.bvh", "bvh/131_02_max.bvh", "bvh/14_19_daz.bvh", "bvh/02_08_swordplay_daz.bvh",
    "bvh/135_03_empi_daz.bvh", "bvh/05_20_mb.bvh", "bvh/05_20_daz.bvh", "bvh/05_11_pirouette_daz.bvh",
    "bvh/94_01_max.bvh", "bvh/60_01_salsa_daz.bvh", "bvh/94_xx_indian04_daz.bvh",
    "noncmu/bandai_dataset-2_walk_elderly_004.bvh", "noncmu/bandai_dataset-1_dance-short_normal_001.bvh",
]
AMC_FILES = [
    ("asfamc/07_02.amc", "asfamc/07.asf"), ("asfamc/07_04.amc", "asfamc/07.asf"), ("asfamc/07_05.amc", "asfamc/07.asf"),
    ("asfamc/09_06.amc", "asfamc/09.asf"), ("asfamc/131_04.amc", "asfamc/131.asf"), ("asfamc/135_06.amc", "asfamc/135.asf"),
    ("asfamc/05_pirouette.amc", "asfamc/05_pirouette.asf"), ("asfamc/93_charleston1.amc", "asfamc/93_charleston.asf"),
    ("asfamc/93_charleston2.amc", "asfamc/93_charleston.asf"), ("asfamc/55_02_lambada.amc", "asfamc/55_lambada.asf"),
    ("asfamc/acrobat_backflip.amc", "asfamc/acrobat_backflip.asf"),
]


@pytest.fixture(scope="session")
def load_data():
    """``load_data("bvh/x.bvh")`` or ``load_data("asfamc/x.amc", "asfamc/x.asf")``, cached per run."""
    import jaxmoc

    cache = {}

    def load(relative, skeleton=None):
        key = (relative, skeleton)
        if key not in cache:
            cache[key] = jaxmoc.load(data_file(relative), None if skeleton is None else data_file(skeleton))
        return cache[key]

    return load


def pytest_collection_modifyitems(config, items):
    """The notebooks run last, and with pytest-xdist each test file stays on one worker.

    Under ``-n 2 --dist loadgroup`` a module's fixtures (and the executables they compile) are built
    once; the research tests and the notebooks share a worker, so the notebooks find what the tests
    compiled in the persistent cache.
    """
    items.sort(key=lambda item: item.path.name == "test_notebooks.py")
    for item in items:
        name = item.path.name
        item.add_marker(pytest.mark.xdist_group("research" if name in ("test_research.py", "test_notebooks.py") else name))
