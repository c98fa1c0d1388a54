"""Benchmarks share the tests' data helpers (tests/conftest.py, loaded under another name)."""

import importlib.util
import os
import sys
from pathlib import Path

import jax

ROOT = Path(__file__).resolve().parents[1]
jax.config.update("jax_compilation_cache_dir", str(Path(os.environ.get("JAXMOC_CACHE", ROOT / ".jax_cache"))))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

_spec = importlib.util.spec_from_file_location("jaxmoc_test_helpers", ROOT / "tests" / "conftest.py")
helpers = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(helpers)
sys.modules["jaxmoc_test_helpers"] = helpers
data_file = helpers.data_file
load_data = helpers.load_data
