"""Test helpers shared by the test files: where the data lives, the clip lists, a cached loader.

Import with ``from helpers import ...`` (``tests/`` is on ``sys.path`` under pytest's default
``prepend`` import mode, which puts the folder of a ``conftest.py``/test file without an
``__init__.py`` first on the path).

Data files come from ``../shared/data/cmu`` (or ``$JAXMOC_DATA``). Outside CI a missing file is
replaced by the package's bundled copy where there is one (:data:`BUNDLED`: byte-identical
files), else its test is skipped; under CI (``CI`` = 1/true/yes) a missing shared file fails the
test, never skips and never falls back.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("JAXMOC_DATA", ROOT.parent / "shared" / "data" / "cmu"))
#: The package's sample folder, found without importing jaxmoc (and so JAX).
PACKAGE_DATA = Path(importlib.util.find_spec("jaxmoc").submodule_search_locations[0]) / "data"
#: Shared data files the package bundles under another name (byte-identical: checked in test_structure).
BUNDLED = {
    "bvh/131_02_max.bvh": "131_02_walk.bvh",
    "asfamc/09_06.amc": "09_06_run.amc",
    "asfamc/09.asf": "09.asf",
}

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


def in_ci() -> bool:
    """Whether ``CI`` is set to 1, true or yes (any case): missing data then fails."""
    return os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")


def bundled_copy(relative: str) -> Path | None:
    """The package's copy of a shared data file, or None where it bundles none."""
    name = BUNDLED.get(relative)
    return None if name is None else PACKAGE_DATA / name


def data_file(relative: str) -> Path:
    """A file of the shared CMU data (``relative`` to :data:`DATA`).

    Missing: under CI the test fails; elsewhere the bundled copy stands in where there is one,
    and the test is skipped where there is none.
    """
    path = DATA / relative
    if path.exists():
        return path
    message = f"shared data file missing: {path} (set JAXMOC_DATA to the folder holding bvh/, asfamc/, noncmu/)"
    if in_ci():
        pytest.fail(message)
    stand_in = bundled_copy(relative)
    if stand_in is not None and stand_in.exists():
        return stand_in
    pytest.skip(message)


_CLIPS: dict = {}


def load_clip(relative: str, skeleton: str | None = None):
    """``load_clip("bvh/x.bvh")`` or ``load_clip("asfamc/x.amc", "asfamc/x.asf")``: a Motion, cached per process."""
    key = (relative, skeleton)
    if key not in _CLIPS:
        import jaxmoc

        _CLIPS[key] = jaxmoc.load(data_file(relative), None if skeleton is None else data_file(skeleton))
    return _CLIPS[key]


def source_channel_values(path) -> "np.ndarray":
    """The ``(T, C)`` channel values of a BVH file's MOTION block, parsed naively (a reference)."""
    import numpy as np

    lines = Path(path).read_text().splitlines()
    start = next(i for i, l in enumerate(lines) if l.strip().lower().startswith("frame time")) + 1
    return np.array([l.split() for l in lines[start:] if l.strip()], float)


#: A two-joint BVH with every feature a reader must handle (6 and 3 channels, an End Site).
GOOD_BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT Leg
  {
    OFFSET 0 -1 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    End Site
    {
      OFFSET 0 -1 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 1 0 0 0 0 10 20 30
0 1 0 0 0 0 11 21 31
"""


def raises_at(path, line, message, call):
    """``call()`` raises exactly MotionFormatError naming ``path`` and ``line``, matching ``message``."""
    from jaxmoc.errors import MotionFormatError

    with pytest.raises(MotionFormatError, match=message) as info:
        call()
    assert type(info.value) is MotionFormatError
    assert info.value.line == line
    assert str(info.value).startswith(f"{path}:{line}: " if line is not None else f"{path}: ")
    assert "\n" not in str(info.value)
    return info.value




def line_is(text, exact, nth=1):
    """1-based number of the ``nth`` line of ``text`` that is ``exact`` once stripped."""
    return [i for i, l in enumerate(text.splitlines(), start=1) if l.strip() == exact][nth - 1]


def line_starting(text, start, nth=1):
    """1-based number of the ``nth`` line of ``text`` that starts with ``start`` once stripped."""
    return [i for i, l in enumerate(text.splitlines(), start=1) if l.strip().startswith(start)][nth - 1]


def with_line(text, number, new):
    """``text`` with its line ``number`` (1-based) replaced by ``new`` (which may hold several lines)."""
    lines = text.splitlines()
    lines[number - 1] = new
    return "\n".join(lines) + "\n"
