"""PGA pose model: exact recovery on synthetic data, monotone behaviour on real clips, gradients."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmoc import quaternions as quat
from jaxmoc.errors import InvalidMotionError
from jaxmoc.pga import PoseModel, intrinsic_mean

#: Finite-difference directions, one fixed seed per parameter (``hash(name)`` varies per process).
DIRECTION_SEEDS = {"t": 0, "geodesics": 1, "mean": 2}


def rng(seed):
    """A generator per test, so a test's data does not depend on which tests ran before it."""
    return np.random.default_rng(seed)


def synthetic(n_joints=10, k=3, frames=400, seed=7):
    """Poses mu . exp(sum t_j v_j) with a known mean and known orthonormal geodesics."""
    gen = rng(seed)
    mean = quat.normalize(gen.normal(size=(n_joints, 4)))
    basis, _ = np.linalg.qr(gen.normal(size=(3 * n_joints, k)))
    t = gen.normal(size=(frames, k)) * np.array([0.5, 0.3, 0.15])[:k]
    t -= t.mean(0)  # the Karcher mean of the data is then mu (to second order; checked below)
    u = t @ basis.T
    rotations = quat.multiply(mean, quat.exp(u.reshape(frames, n_joints, 3)))
    return mean, basis, t, rotations


def test_karcher_mean_recovers_a_known_mean_and_ignores_sign_flips():
    gen = rng(1)
    mean = quat.normalize(gen.normal(size=(5, 4)))
    # symmetric perturbations: +v and -v about the mean, so the Karcher mean is exactly mean
    v = gen.normal(size=(100, 5, 3)) * 0.4
    q = quat.multiply(mean, quat.exp(np.concatenate([v, -v])))
    q = q * gen.choice([-1.0, 1.0], (200, 5, 1))
    mu = np.asarray(intrinsic_mean(jnp.asarray(q, jnp.float32)))
    assert np.all(np.abs(np.abs(np.sum(mu * mean, -1)) - 1) < 1e-6)


def test_fit_recovers_span_of_known_geodesics_and_sum_form_is_exact():
    gen = rng(2)
    mean, basis, t, rotations = synthetic()
    model = PoseModel.fit(jnp.asarray(rotations, jnp.float32), k=3)
    # The fitted mean is the Karcher mean of the data: the tangent vectors there average to zero.
    u = np.asarray(model.tangent(jnp.asarray(rotations, jnp.float32)))
    assert np.abs(u.mean(0)).max() < 1e-5
    fitted = np.asarray(model.geodesics).reshape(3, -1).T
    # principal angles between the true and fitted spans (the mean moves slightly: ~1e-3 rad)
    cosines = np.linalg.svd(basis.T @ fitted, compute_uv=False)
    assert np.max(np.arccos(np.clip(cosines, -1, 1))) < 5e-3
    assert float(model.explained_variance()[-1]) > 0.9999
    # decode(encode(p)) == p in the sum form, for poses on the model's span
    on_span = model.decode(jnp.asarray(gen.normal(size=(50, 3)) * 0.3, jnp.float32))
    again = model.decode(model.encode(on_span))
    assert np.max(np.abs(np.abs(np.sum(np.asarray(again) * np.asarray(on_span), -1)) - 1)) < 1e-6
    np.testing.assert_allclose(np.asarray(model.encode(model.decode(jnp.ones(3) * 0.2))), 0.2, atol=1e-5)


def test_product_form_with_refinement_inverts_decode():
    gen = rng(3)
    _, _, _, rotations = synthetic()
    model = PoseModel.fit(jnp.asarray(rotations, jnp.float32), k=3, form="product")
    t = jnp.asarray(gen.normal(size=(20, 3)) * 0.3, jnp.float32)
    rough = model.encode(model.decode(t))
    refined = model.encode(model.decode(t), refine_steps=10)
    assert float(jnp.max(jnp.abs(refined - t))) < 1e-4 < float(jnp.max(jnp.abs(rough - t)))


@pytest.fixture(scope="module")
def walk_model(load_data):
    m = load_data("bvh/131_02_max.bvh")
    return m, PoseModel.fit(m)


def test_real_clip_error_decreases_with_k_and_variance_reaches_one(walk_model):
    m, full = walk_model
    rot = jnp.asarray(m.rotations[:, 1:], jnp.float32)
    ev = np.asarray(full.explained_variance())
    assert full.k == 3 * (m.skeleton.num_joints - 1)
    assert np.all(np.diff(ev) >= -1e-7) and ev[-1] == pytest.approx(1.0, abs=1e-6)
    errors = []
    for k in (1, 2, 4, 8, 12, 15, 30, full.k):
        proj = full.truncate(k).project(rot)
        errors.append(float(jnp.mean(quat.geodesic_distance(proj, rot))))
    assert all(b <= a + 1e-6 for a, b in zip(errors, errors[1:])), errors
    assert errors[-1] < 1e-3  # full rank: lossless up to float error


def test_k_by_variance_and_constant_joints_cost_nothing(walk_model):
    m, full = walk_model
    model = PoseModel.fit(m, variance=0.95)
    ev = np.asarray(full.explained_variance())
    assert ev[model.k - 1] >= 0.95 - 1e-6 and (model.k == 1 or ev[model.k - 2] < 0.95)
    constant = np.all(np.abs(m.rotations[:, 1:] - m.rotations[:1, 1:]) < 1e-12, axis=(0, 2))
    assert constant.any()  # cgspeed files have joints that never move
    assert np.abs(np.asarray(model.geodesics)[:, constant]).max() < 1e-5


def test_gradients_match_finite_differences(walk_model):
    m, full = walk_model
    model = full.truncate(6)
    target = jnp.asarray(m.rotations[::50, 1:], jnp.float32)
    t = model.encode(target) * 1.1

    @eqx.filter_jit
    def loss(model, t):
        return jnp.sum(jnp.square(model.tangent(model.decode(t)) - model.tangent(target)))

    for form in ("sum", "product"):
        mod = model.with_form(form)
        g_model, g_t = eqx.filter_jit(eqx.filter_grad(loss))(mod, t), eqx.filter_jit(jax.grad(loss, argnums=1))(mod, t)
        for leaf in (g_model.mean, g_model.geodesics, g_t):
            assert np.all(np.isfinite(np.asarray(leaf)))
        for name, direction in [("t", None), ("geodesics", None), ("mean", None)]:
            key = jax.random.PRNGKey(DIRECTION_SEEDS[name])
            if name == "t":
                d = jax.random.normal(key, t.shape) * 1e-3
                fd = (loss(mod, t + d) - loss(mod, t - d)) / 2
                an = jnp.vdot(g_t, d)
            else:
                leaf = getattr(mod, name)
                d = jax.random.normal(key, leaf.shape) * 1e-3
                plus = eqx.tree_at(lambda x: getattr(x, name), mod, leaf + d)
                minus = eqx.tree_at(lambda x: getattr(x, name), mod, leaf - d)
                fd = (loss(plus, t) - loss(minus, t)) / 2
                an = jnp.vdot(getattr(g_model, name), d)
            np.testing.assert_allclose(float(an), float(fd), rtol=3e-2, atol=1e-5)


def test_degenerate_inputs(walk_model):
    m, _ = walk_model
    single = PoseModel.fit(m.slice(0, 1), k=4)
    rot = jnp.asarray(m.rotations[:1, 1:], jnp.float32)
    assert np.max(np.asarray(quat.geodesic_distance(single.project(rot), rot))) < 1e-6
    assert np.all(np.asarray(single.explained_variance()) == 1.0)
    still = np.broadcast_to(m.rotations[:1], (30, *m.rotations.shape[1:]))
    frozen = PoseModel.fit(m.replace(rotations=still, root_positions=m.root_positions[:30]), k=3)
    assert float(jnp.max(frozen.variances)) < 1e-10
    big = PoseModel.fit(m, k=10_000)
    assert big.k == 3 * (m.skeleton.num_joints - 1)
    bad = np.array(m.rotations[:10, 1:])
    bad[3, 2, 0] = np.nan
    with pytest.raises(InvalidMotionError, match="NaN"):
        PoseModel.fit(bad)
    with pytest.raises(InvalidMotionError):
        PoseModel.fit(np.zeros((0, 3, 4)))
