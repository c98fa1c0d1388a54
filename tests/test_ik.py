"""IK in geodesic coordinates on a real clip: exact targets, real targets, bad targets (gradients: test_research)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmoc
from jaxmoc.ik import CONVERGED, INVALID_TARGET, MAX_STEPS, EndPointResidual, IKOptions, IKSolver, Status, solve_frames, solve_ik
from jaxmoc.ik.solve import dense_jacobian
from jaxmoc.kinematics import Kinematics
from jaxmoc.pga import PoseModel

# key_steps == refine_steps: one compiled solve serves the whole module
OPTIONS = IKOptions(key_steps=20, refine_steps=20, chunk=256, polish_rounds=5)


@pytest.fixture(scope="module")
def setup(load_data):
    m = load_data("bvh/131_02_max.bvh").slice(0, 256)
    model = PoseModel.fit(m, k=12)
    kin = Kinematics.from_skeleton(m.skeleton)
    ends = m.skeleton.default_end_points()
    positions = jaxmoc.global_positions(m)
    return m, model, kin, ends, positions


def solve(setup, targets, root_q=None, root_p=None, options=OPTIONS):
    m, model, kin, ends, _ = setup
    return solve_ik(model, kin, ends, m.root_positions if root_p is None else root_p,
                    m.rotations[:, 0] if root_q is None else root_q, targets, height=m.skeleton.height(), options=options)


def test_targets_from_known_coordinates_are_met(setup):
    m, model, kin, ends, _ = setup
    t_true = model.encode(jnp.asarray(m.rotations[:, 1:], jnp.float32))  # realistic, smooth coordinates
    rotations = model.full_rotations(t_true, jnp.asarray(m.rotations[:, 0], jnp.float32))
    targets = kin.positions(jnp.asarray(m.root_positions, jnp.float32), rotations)[:, list(ends)]
    # From t = 0 for every frame: an interpolated start can land a frame in another local minimum.
    result = solve(setup, targets, options=IKOptions(stride=1, max_steps=200, chunk=256))
    h = m.skeleton.height()
    got = kin.positions(jnp.asarray(m.root_positions, jnp.float32), result.rotations)[:, list(ends)]
    assert float(jnp.max(jnp.linalg.norm(got - targets, axis=-1))) < 1e-4 * h
    assert np.mean(np.asarray(result.status) == CONVERGED) > 0.95
    # with 5 end points and 12 coordinates, t is not unique; it should still be near the truth
    assert float(jnp.median(jnp.linalg.norm(result.t - t_true, axis=-1) / jnp.linalg.norm(t_true, axis=-1))) < 0.5


def test_real_targets_do_at_least_as_well_as_projection(setup):
    m, model, kin, ends, positions = setup
    targets = positions[:, list(ends)]
    result = solve(setup, targets)
    assert np.all(np.isfinite(np.asarray(result.t)))
    projected = model.full_rotations(model.encode(jnp.asarray(m.rotations[:, 1:], jnp.float32)),
                                     jnp.asarray(m.rotations[:, 0], jnp.float32))
    proj_pos = np.asarray(kin.positions(jnp.asarray(m.root_positions, jnp.float32), projected))[:, list(ends)]
    ik_pos = np.asarray(kin.positions(jnp.asarray(m.root_positions, jnp.float32), result.rotations))[:, list(ends)]
    ik_err = np.linalg.norm(ik_pos - targets, axis=-1)
    proj_err = np.linalg.norm(proj_pos - targets, axis=-1)
    assert ik_err.mean() <= proj_err.mean() and ik_err.max() <= proj_err.max()
    np.testing.assert_allclose(np.asarray(result.residual), np.sqrt(np.mean(ik_err**2, -1)), rtol=1e-3, atol=1e-5)


def test_unreachable_and_nan_targets_get_their_status(setup):
    m, model, kin, ends, positions = setup
    targets = np.array(positions[:, list(ends)], np.float32)
    h = m.skeleton.height()
    clean = solve(setup, targets)
    targets[10, 0] += np.array([10 * h, 0, 0], np.float32)  # ten body heights away
    targets[21, 1, 2] = np.nan
    root_q = np.array(m.rotations[:, 0])
    root_q[30] = np.nan
    result = solve(setup, targets, root_q=root_q)
    status = np.asarray(result.status)
    assert status[21] == INVALID_TARGET and status[30] == INVALID_TARGET
    assert float(result.residual[10]) > 2 * h  # the unreachable frame is reported by its residual
    assert np.all(np.isfinite(np.asarray(result.rotations)[10]))
    # frames are solved independently (none of 10, 21, 30 is a key frame): the others are untouched
    others = np.setdiff1d(np.arange(len(status)), [10, 21, 30])
    np.testing.assert_allclose(np.asarray(result.t)[others], np.asarray(clean.t)[others], atol=1e-5)
    assert np.all(np.isfinite(np.asarray(result.t)))


def test_statuses_have_names():
    assert [s.describe() for s in Status] == ["converged", "max steps", "nonfinite", "invalid target"]
    assert (CONVERGED, MAX_STEPS, INVALID_TARGET) == (0, 1, 3)
    with pytest.raises(ValueError, match="linear_solver"):
        IKSolver(linear_solver="lu")
    with pytest.raises(ValueError, match="jac must be one of 'dense', 'fwd', 'bwd'"):
        IKSolver(jac="central")


def test_qr_and_reverse_mode_reach_the_default_solution(setup):
    """The other linear solve and Jacobian mode (together: one compile) find the same minimum as
    Cholesky + forward mode."""
    solver = IKSolver(linear_solver="qr", jac="bwd")
    m, model, kin, ends, positions = setup
    frames = slice(0, 64)
    model = model.truncate(6)  # a smaller solve compiles faster; the solvers' paths are the same
    residual = EndPointResidual(model, kin, tuple(ends), (0,), float(m.skeleton.height()))
    args = (jnp.zeros((64, model.k)), jnp.asarray(m.root_positions[frames], jnp.float32),
            jnp.asarray(m.rotations[frames, :1], jnp.float32), jnp.asarray(positions[frames][:, list(ends)], jnp.float32))
    t_ref, status_ref, _ = solve_frames(residual, IKSolver(rtol=1e-6, atol=1e-7), 100, *args)
    t, status, steps = solve_frames(residual, IKSolver(rtol=1e-6, atol=1e-7, linear_solver=solver.linear_solver,
                                                       jac=solver.jac), 100, *args)
    both = (np.asarray(status) == CONVERGED) & (np.asarray(status_ref) == CONVERGED)
    assert both.mean() > 0.9
    # same end-point fit (t itself is not unique with 5 end points and 12 coordinates)
    def fit(t):
        return jax.vmap(lambda t, p, q, x: jnp.linalg.norm(residual(t, (p, q, x, None))))(t, *args[1:])

    np.testing.assert_allclose(np.asarray(fit(t))[both], np.asarray(fit(t_ref))[both], rtol=1e-2, atol=1e-5)
    np.testing.assert_allclose(np.asarray(t)[both], np.asarray(t_ref)[both], atol=2e-2)


def test_a_step_budget_takes_exactly_the_steps_of_a_static_max_steps(setup):
    """StepBudget (the budget as data, so every stage shares one executable) against optimistix's
    own static ``max_steps``: the same coordinates, bit for bit, and the same outcome; per-frame
    budgets in one batch give each frame what a uniform budget gives it."""
    import optimistix as optx

    m, model, kin, ends, positions = setup
    residual = EndPointResidual(model, kin, tuple(ends), (0,), float(m.skeleton.height()))
    n = 256
    near = model.encode(jnp.asarray(m.rotations[:n, 1:], jnp.float32))
    root_p, root_q = jnp.asarray(m.root_positions[:n], jnp.float32), jnp.asarray(m.rotations[:n, :1], jnp.float32)
    # targets of a pose near the start: LM converges in 16 to 35 steps
    targets = kin.positions(root_p, model.full_rotations(near + 0.05, root_q[:, 0]))[:, list(ends)]
    args = (near, root_p, root_q, targets)
    solver = OPTIONS.solver()

    @jax.jit
    def static_thirty(t0, p, q, x):
        def one(t, p, q, x):
            sol = optx.least_squares(dense_jacobian(residual), solver.optimistix(), t, args=(p, q, x, None),
                                     max_steps=30, throw=False, options={"jac": "fwd"})
            return sol.value, sol.result == optx.RESULTS.successful, sol.stats["num_steps"]
        return jax.vmap(one)(t0, p, q, x)

    t_ref, converged_ref, steps_ref = static_thirty(*args)
    t30, status30, steps30 = solve_frames(residual, solver, jnp.int32(30), *args)
    np.testing.assert_array_equal(np.asarray(t30), np.asarray(t_ref))
    np.testing.assert_array_equal(np.asarray(steps30), np.asarray(steps_ref))
    np.testing.assert_array_equal(np.asarray(status30) == CONVERGED, np.asarray(converged_ref))
    assert set(np.unique(np.asarray(status30))) == {CONVERGED, MAX_STEPS}  # both outcomes are exercised

    budgets = np.resize(np.array([1, 3, 20, 30], np.int32), n)
    t_mixed, status_mixed, steps_mixed = map(np.asarray, solve_frames(residual, solver, jnp.asarray(budgets), *args))
    for b in (1, 3, 20, 30):
        # a (n,) array like the mixed budgets: the same executable
        t_b, status_b, steps_b = map(np.asarray, solve_frames(residual, solver, jnp.full(n, b, jnp.int32), *args))
        rows = budgets == b
        np.testing.assert_array_equal(t_mixed[rows], t_b[rows])
        np.testing.assert_array_equal(status_mixed[rows], status_b[rows])
        assert np.all(steps_mixed[rows] <= b) and np.all((steps_mixed[rows] == b) | (status_mixed[rows] == CONVERGED))


def test_the_stored_solve_is_loaded_in_place_of_a_trace_and_solves_alike(setup, tmp_path, monkeypatch):
    """A process that finds the solve in the executable store deserializes it (no trace) and gets
    the decode of the process that traced it, bit for bit."""
    import collections

    from jaxmoc import cache

    m, model, kin, ends, positions = setup
    targets = positions[:, list(ends)]
    monkeypatch.setattr(cache, "_store", tmp_path / "executables")
    monkeypatch.setattr(cache, "_memory", collections.OrderedDict())
    before = dict(built=cache.ExecutableStats.built, loaded=cache.ExecutableStats.loaded)
    traced = solve(setup, targets)
    assert cache.ExecutableStats.built == before["built"] + 2  # the solve and the final FK
    assert len(list((tmp_path / "executables").glob("*.jmx"))) == 2
    cache._memory.clear()  # what a new process has in memory
    loaded = solve(setup, targets)
    assert cache.ExecutableStats.loaded == before["loaded"] + 2 and cache.ExecutableStats.built == before["built"] + 2
    for field in ("t", "rotations", "status", "residual", "steps"):
        np.testing.assert_array_equal(getattr(loaded, field), getattr(traced, field))


def test_solve_ik_refuses_a_trace_and_options_refuse_bad_budgets(setup):
    m, model, kin, ends, positions = setup
    with pytest.raises(TypeError, match="solve_frames"):
        jax.jit(lambda x: solve(setup, x).t)(jnp.asarray(positions[:, list(ends)]))
    for bad in (-1, 1.5, True, 10**6):
        with pytest.raises(ValueError, match="refine_steps"):
            IKOptions(refine_steps=bad)


def test_the_dense_jacobian_residual_has_the_residuals_derivatives(setup):
    """``jac="dense"`` (the default) hands optimistix the residual with a materialized Jacobian as
    its JVP: its derivatives in t, in the targets and in the model's arrays are the residual's own."""
    m, model, kin, ends, positions = setup
    residual = EndPointResidual(model, kin, tuple(ends), (0,), float(m.skeleton.height()), prior=0.02)
    t = model.encode(jnp.asarray(m.rotations[40:41, 1:], jnp.float32))[0] + 0.1
    frame = (jnp.asarray(m.root_positions[40], jnp.float32), jnp.asarray(m.rotations[40, :1], jnp.float32),
             jnp.asarray(positions[40, list(ends)], jnp.float32), None)

    @eqx.filter_jit
    def derivatives(r, t, frame, use_dense: bool):
        """The value, d/dt forward and reverse, d/d(targets), and the gradient in the model's geodesics."""
        wrap = dense_jacobian if use_dense else (lambda f: f)
        f = wrap(r)
        of_target = jax.jacfwd(lambda x: f(t, (frame[0], frame[1], x, None)))(frame[2])
        of_model = jax.grad(lambda r2: jnp.sum(wrap(r2)(t, frame) ** 2))(r)
        return f(t, frame), jax.jacfwd(f)(t, frame), jax.jacrev(f)(t, frame), of_target, of_model.model.geodesics

    got, want = derivatives(residual, t, frame, True), derivatives(residual, t, frame, False)
    np.testing.assert_array_equal(np.asarray(got[0]), np.asarray(want[0]))
    for g, w in zip(got[1:], want[1:]):
        np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("field, value, words", [
    ("polish_rounds", 10**9, "polish_rounds must be an integer from 0 to 100"),
    ("chunk", 0, "chunk must be an integer from 1 to 4096"),
    ("stride", "x", "stride must be an integer"),
    ("prior", float("nan"), "prior must be a finite number from 0"),
    ("rtol", 0.0, "rtol must be a finite number above 0"),
    ("max_steps", True, "max_steps must be an integer"),
])
def test_every_ik_option_is_checked(field, value, words):
    """A file's header sets these: a forged one is an error, not a hang or a silent mean pose."""
    with pytest.raises(ValueError, match=words):
        IKOptions(**{field: value})
