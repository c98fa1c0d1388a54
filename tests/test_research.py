"""The research path: the decoded distortion differentiated through the IK, and training the pose model.

One compiled executable (``distortion_and_gradient`` at 128 frames, k = 12) serves every check here
and the research notebook.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmoc
from jaxmoc import research
from jaxmoc.codec import CodecSettings, encode, read

SETTINGS = CodecSettings(geodesics=12)
# every 8th frame of the bundled walk, leaving out frame 0 (the cgspeed T-pose)
FRAMES = np.arange(4, 1247, 8)[:128]


@pytest.fixture(scope="module")
def walk():
    motion = jaxmoc.load(jaxmoc.sample_path("walk"))
    model, problem, t0 = research.training_problem(motion, SETTINGS, FRAMES)
    params = research.parameters_of(model)
    (_, (t, _)), _ = research.distortion_and_gradient(params, model, problem, t0)
    # again from the solution: the finite differences below start there too
    (d, (t, converged)), grads = research.distortion_and_gradient(params, model, problem, t)
    return motion, model, problem, t, float(d), converged, grads


def _distortion(model, params, problem, t):
    (d, _), _ = research.distortion_and_gradient(params, model, problem, t)
    return float(d)


def _unit(tree, rng):
    leaves, structure = jax.tree.flatten(tree)
    leaves = [jnp.asarray(rng.normal(size=x.shape), x.dtype) for x in leaves]
    norm = np.sqrt(sum(float(jnp.sum(x * x)) for x in leaves))
    return jax.tree.unflatten(structure, [x / norm for x in leaves])


def _dot(a, b):
    return sum(float(jnp.vdot(x, y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def test_decode_converges_and_distortion_is_the_metric(walk):
    motion, model, problem, t, d, converged, _ = walk
    # at float32 tolerances a frame or two may stop on the step budget, already at its minimum
    assert float(jnp.mean(converged)) >= 0.97
    rotations = model.full_rotations(t, problem.fixed_rotations, problem.fixed_joints)
    decoded = problem.kinematics.positions(problem.root_positions, rotations, problem.translations)
    reference = jaxmoc.global_positions(motion)[FRAMES]
    assert d == pytest.approx(jaxmoc.metrics.distortion(reference, np.asarray(decoded)), rel=1e-4)
    # the converged solve fits the end joints better than the tangent projection it started from
    start = model.full_rotations(research.start_coordinates(model, motion.rotations, FRAMES), problem.fixed_rotations)
    start_ends = np.asarray(problem.kinematics.positions(problem.root_positions, start))[:, list(problem.end_points)]
    ends = np.asarray(decoded)[:, list(problem.end_points)]
    targets = np.asarray(problem.targets)
    assert np.linalg.norm(ends - targets, axis=-1).mean() < np.linalg.norm(start_ends - targets, axis=-1).mean()


def test_model_gradient_matches_finite_differences(walk):
    _, model, problem, t, d, _, (grad, _) = walk
    params = research.parameters_of(model)
    norm = research.norm(grad)
    steepest = jax.tree.map(lambda g: g / norm, grad)
    # along the gradient the derivative is ``norm`` itself; a random direction sees a small part of
    # it (about 0.65 of a norm near 11; central differences give 0.66 at eps 1e-2, 0.68 at 3e-3),
    # so its check is relative only: an absolute term scaled by ``norm`` would let a third through
    random = _unit(params, np.random.default_rng(0))
    for direction, rtol, atol in ((steepest, 0.05, 0.02 * norm), (random, 0.1, 0.0)):
        eps = 1e-2
        plus = _distortion(model, research.moved(params, direction, eps), problem, t)
        minus = _distortion(model, research.moved(params, direction, -eps), problem, t)
        fd = (plus - minus) / (2 * eps)
        assert fd == pytest.approx(_dot(grad, direction), rel=rtol, abs=atol), (fd, _dot(grad, direction))
    assert abs(_dot(grad, random)) > 0.02 * norm  # not vacuous: the random direction sees the gradient
    assert norm > 1.0  # the plain PGA basis is not a stationary point of the decoded distortion


def test_target_gradient_matches_finite_differences(walk):
    _, model, problem, t, _, _, (_, grad_problem) = walk
    params = research.parameters_of(model)
    rng = np.random.default_rng(1)
    # move every target by ~1 mm (file units are cm here) in a random direction
    step = jnp.asarray(rng.normal(size=problem.targets.shape), jnp.float32) * 0.1
    shifted = lambda s: research.DecodeProblem(problem.kinematics, problem.root_positions, problem.fixed_rotations,
                                               problem.targets + s * step, problem.reference, problem.translations,
                                               problem.end_points, problem.fixed_joints, problem.scale)
    fd = (_distortion(model, params, shifted(1.0), t) - _distortion(model, params, shifted(-1.0), t)) / 2
    assert fd == pytest.approx(float(jnp.vdot(grad_problem.targets, step)), rel=0.1)


def test_gradient_steps_lower_the_decoded_distortion(walk):
    motion, model, problem, t, d, _, _ = walk
    trained, t_trained, log = research.train(model, problem, t, steps=5)
    assert log.distortions[0] == pytest.approx(d, rel=1e-5)
    assert len(log.distortions) == 6 and all(b < a for a, b in zip(log.distortions, log.distortions[1:]))
    assert log.distortions[-1] < 0.92 * log.distortions[0]
    assert trained.k == model.k and trained.joints == model.joints and trained.form == model.form
    np.testing.assert_allclose(np.linalg.norm(np.asarray(trained.mean), axis=-1), 1.0, atol=1e-5)
    # the trained model is what a file carries: quantized to the codec's model step, nothing else
    stored = read(encode(motion, SETTINGS, full_model=trained).data)
    assert np.max(np.abs(np.asarray(stored.model.geodesics) - np.asarray(trained.geodesics))) <= SETTINGS.model_step / 2 + 1e-6


def test_a_process_finds_the_gradient_program_stored_and_computes_the_same(walk, monkeypatch):
    """The gradient's executable is stored (jaxmoc.cache): a process without it in memory loads it
    instead of tracing the solve and its adjoint again, and gets the same numbers, bit for bit."""
    import collections

    from jaxmoc import cache

    _, model, problem, t, _, _, _ = walk
    params = research.parameters_of(model)
    before = research.distortion_and_gradient(params, model, problem, t)
    monkeypatch.setattr(cache, "_memory", collections.OrderedDict())  # what a new process has in memory
    built, loaded = cache.ExecutableStats.built, cache.ExecutableStats.loaded
    again = research.distortion_and_gradient(params, model, problem, t)
    assert (cache.ExecutableStats.built, cache.ExecutableStats.loaded) == (built, loaded + 1)
    for a, b in zip(jax.tree.leaves(before), jax.tree.leaves(again), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert jax.tree.structure(before) == jax.tree.structure(again)
