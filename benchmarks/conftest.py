import os
import sys
from pathlib import Path

import jax

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
jax.config.update("jax_compilation_cache_dir", str(Path(os.environ.get("JAXMOC_CACHE", ROOT / ".jax_cache"))))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

from conftest import data_file, load_data  # noqa: E402,F401  (shared fixtures)
