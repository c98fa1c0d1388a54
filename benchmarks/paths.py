"""Where the benchmark scripts find the checkout, the data and their results folder.

``JAXMOC_DATA`` names the motion capture folder (default ``../shared/data/cmu`` beside the
checkout). The scripts run as ``python benchmarks/NAME.py``, which puts this folder on the path.
"""

import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("JAXMOC_DATA", ROOT.parent / "shared" / "data" / "cmu"))
RESULTS = ROOT / "benchmarks" / "results"
