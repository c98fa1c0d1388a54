"""Benchmarks share the tests' data helpers (``tests/helpers.py``: ``tests/`` is on ``sys.path``
through pyproject's pytest ``pythonpath``) and their compilation cache."""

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
