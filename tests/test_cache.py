"""The executable store (jaxmoc.cache): what it keeps, and that a bad file is never run.

The IK solve's own round trip (stored, loaded, bit-identical) is in test_ik.py; here a small
function stands in, so that each refusal and rebuild costs milliseconds, not a trace of the solve.
"""

import collections
import hashlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmoc
from jaxmoc import cache


def program(x, y):
    return jnp.sin(x) @ y, jnp.cumsum(y)


ARGS = (jax.ShapeDtypeStruct((4, 3), jnp.float32), jax.ShapeDtypeStruct((3,), jnp.float32))
X, Y = np.arange(12, dtype=np.float32).reshape(4, 3) / 7, np.array([0.5, -1.0, 2.0], np.float32)


@pytest.fixture
def store(tmp_path, monkeypatch):
    monkeypatch.setattr(cache, "_store", tmp_path / "executables")
    monkeypatch.setattr(cache, "_memory", collections.OrderedDict())
    return tmp_path / "executables"


def fresh(name="test.program", args=ARGS):
    """What a new process does: nothing in memory, the store as it is."""
    cache._memory.clear()
    return cache.executable(name, program, args, static="v1")


def counts():
    s = cache.ExecutableStats
    return s.built, s.loaded, s.rejected


def expected():
    return [np.asarray(v) for v in jax.jit(program)(X, Y)]


def test_a_program_is_built_once_then_loaded_and_gives_the_traced_values(store):
    b, l, r = counts()
    first = fresh()
    (path,) = store.glob("*.jmx")
    assert path.read_bytes().startswith(cache.MAGIC)
    second = fresh()
    assert counts() == (b + 1, l + 1, r)
    for f in (first, second):
        for got, want in zip(f(X, Y), expected()):
            np.testing.assert_array_equal(np.asarray(got), want)
    assert cache.executable("test.program", program, ARGS, static="v1") is second  # then from memory


def corrupt_flip(data):
    i = len(data) // 2
    return data[:i] + bytes([data[i] ^ 1]) + data[i + 1:]


def corrupt_with_checksum(data):
    payload = b"not a program" * 10
    return cache.MAGIC + hashlib.sha256(payload).digest() + payload


@pytest.mark.parametrize("damage", [corrupt_flip, lambda d: d[: len(d) - 100], lambda d: b"JMXPROG0" + d[8:],
                                    lambda d: b"", corrupt_with_checksum],
                         ids=["flipped byte", "truncated", "old magic", "empty", "garbage with a valid checksum"])
def test_a_damaged_file_is_refused_deleted_and_rebuilt(store, damage):
    fresh()
    (path,) = store.glob("*.jmx")
    path.write_bytes(damage(path.read_bytes()))
    b, l, r = counts()
    f = fresh()
    assert counts() == (b + 1, l, r + 1)
    for got, want in zip(f(X, Y), expected()):
        np.testing.assert_array_equal(np.asarray(got), want)
    assert fresh() is not None and counts() == (b + 1, l + 1, r + 1)  # the rebuilt file is good


def test_a_valid_program_of_another_signature_is_refused(store):
    """A whole, checksummed program under the wrong key (a renamed file) is checked against the
    arguments it is loaded for, and refused."""
    other = (jax.ShapeDtypeStruct((5, 3), jnp.float32), ARGS[1])
    fresh(args=other)
    (other_path,) = store.glob("*.jmx")
    fresh()
    (path,) = set(store.glob("*.jmx")) - {other_path}
    path.write_bytes(other_path.read_bytes())
    b, l, r = counts()
    fresh()
    assert counts() == (b + 1, l, r + 1)


def test_what_selects_the_program_is_in_the_key(store, monkeypatch):
    """Another name, static description, shape, dtype, library version or source gives another key:
    a stale program cannot be found."""
    base = cache._key("test.program", "v1", ARGS)
    assert base == cache._key("test.program", "v1", ARGS)
    assert base != cache._key("test.other", "v1", ARGS)
    assert base != cache._key("test.program", "v2", ARGS)
    assert base != cache._key("test.program", "v1", (jax.ShapeDtypeStruct((4, 3), jnp.float16), ARGS[1]))
    assert base != cache._key("test.program", "v1", (ARGS[0], jax.ShapeDtypeStruct((2,), jnp.float32)))
    assert base != cache._key("test.program", "v1", (ARGS[0], (ARGS[1],)))
    environment = cache._environment()
    assert jax.__version__ in environment
    monkeypatch.setattr(cache, "_environment_text", environment.replace(jax.__version__, "0.0.0"))
    assert base != cache._key("test.program", "v1", ARGS)


def test_an_unwritable_store_costs_only_a_trace(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the store's folder should be")
    monkeypatch.setattr(cache, "_store", blocker / "executables")
    monkeypatch.setattr(cache, "_memory", collections.OrderedDict())
    for got, want in zip(fresh()(X, Y), expected()):
        np.testing.assert_array_equal(np.asarray(got), want)


def test_float64_arguments_are_keyed_and_checked_as_jax_traces_them(store):
    """Without x64, JAX traces float64 as float32: the stored program must be found again, not
    refused for its float32 signature and rebuilt in every process."""
    args64 = (jax.ShapeDtypeStruct((4, 3), np.float64), jax.ShapeDtypeStruct((3,), np.float64))
    fresh(args=args64)
    b, l, r = counts()
    fresh(args=args64)
    assert counts() == (b, l + 1, r)


def test_the_encoders_fk_and_pose_model_fit_are_stored_programs(store):
    """The whole-clip FK and the padded PGA fit, which every first compress of a process runs, go
    through the store: a new process loads them (tracing them cost 0.6 s and 0.85 s of a short
    clip's first compress) and gets what the jitted functions give."""
    import jaxmoc
    from jaxmoc.kinematics import Kinematics, clip_positions, global_positions
    from jaxmoc.pga import fit_pga, fit_pga_padded

    walk = jaxmoc.load(jaxmoc.sample_path("walk")).slice(1, 301)
    kinematics = Kinematics.from_skeleton(walk.skeleton)
    inner = np.asarray(walk.rotations[:, 1:], np.float32)

    def both():
        return clip_positions(kinematics, walk.root_positions, walk.rotations), fit_pga_padded(inner)

    b, l, r = counts()
    cache._memory.clear()
    built = both()
    assert counts() == (b + 2, l, r)
    cache._memory.clear()  # a new process: nothing in memory
    loaded = both()
    assert counts() == (b + 2, l + 2, r)
    np.testing.assert_array_equal(loaded[0], built[0])
    for got, want in zip(loaded[1], built[1]):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    direct = global_positions(kinematics, jnp.asarray(walk.root_positions, jnp.float32),
                              jnp.asarray(walk.rotations, jnp.float32))
    np.testing.assert_allclose(built[0], np.asarray(direct), atol=1e-5)
    padded = np.concatenate([inner, np.repeat(inner[-1:], 512 - 300, axis=0)])
    mean, _, values = fit_pga(jnp.asarray(padded), jnp.asarray((np.arange(512) < 300).astype(np.float32)))
    np.testing.assert_allclose(np.asarray(built[1][0]), np.asarray(mean), atol=1e-6)
    np.testing.assert_allclose(np.asarray(built[1][2]), np.asarray(values), rtol=1e-4, atol=1e-9)


@pytest.mark.parametrize("given, expected", [
    (None, jaxmoc.COMPILE_FLAG),
    ("--xla_cpu_max_isa=AVX2", "--xla_cpu_max_isa=AVX2 " + jaxmoc.COMPILE_FLAG),
    ("--xla_cpu_use_fusion_emitters=true", "--xla_cpu_use_fusion_emitters=true"),  # the user's choice is kept
])
def test_importing_jaxmoc_adds_its_compile_flag_unless_the_user_named_it(given, expected):
    import os
    import subprocess
    import sys
    from importlib.metadata import version

    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    if given is not None:
        env["XLA_FLAGS"] = given
    out = subprocess.run([sys.executable, "-c", "import os, jaxmoc; print(os.environ.get('XLA_FLAGS'))"],
                         capture_output=True, text=True, env=env, check=True, timeout=60)
    if not version("jaxlib").startswith(jaxmoc._COMPILE_FLAG_JAXLIB):  # a series it was not measured on
        expected = str(given)
    assert out.stdout.strip() == expected


def test_the_compile_flag_is_left_out_once_jax_has_started():
    """XLA read its flags when JAX first computed: changing them after would only file programs
    under another cache key."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    code = "import os, jax; jax.numpy.ones(1).block_until_ready(); import jaxmoc; print(os.environ.get('XLA_FLAGS'))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True, timeout=60)
    assert out.stdout.strip() == "None"
