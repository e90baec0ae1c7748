"""The smoothed-contact backward pass (`engine_mjx.with_smoothed_backward`, issue 27 part 2(b)):
one MJX substep of a standing robot whose forward is the real model and whose gradient is the
softer contact model's (`params.ContactSmoothing`), float64.

Measured when written (2026-12-25): the custom gradient of a random projection of the next joint
velocities with respect to the 18 motor torques equals the central finite difference of the
*smoothed* model's step to 1.3e-7 (relative to its largest entry; asserted 1e-5), and differs
from the real model's gradient by 97 % of its largest entry with the six feet on the ground.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hexapod_mjx.engine_mjx import smoothed
from hexapod_mjx.params import ContactSmoothing
from hexapod_mjx.sim import HexapodSim

FD_STEP = 1e-6  # absolute, in N m of motor torque
FD_RTOL = 1e-5  # observed 1.3e-7


@pytest.fixture(scope="module")
def setup():
    smoothing = ContactSmoothing()
    soft = HexapodSim(dtype=jnp.float64, backward=smoothing)
    real = HexapodSim(dtype=jnp.float64)
    state = soft.reset(jax.random.PRNGKey(0), 1)
    for _ in range(100):  # 0.4 s: settled on its six feet
        state = soft.step(state, jnp.zeros((1, 18)))
    one = jax.tree_util.tree_map(lambda x: x[0], state)
    model, data = soft.model_for(one.variation), one.data
    weights = jnp.asarray(np.random.default_rng(0).normal(size=model.nv))

    def objective(step, m, d, torque):
        return jnp.dot(weights, step(m, d, torque).qvel)

    fns = dict(
        custom=jax.jit(lambda d, t: objective(soft.engine.step, model, d, t)),
        real=jax.jit(lambda d, t: objective(real.engine.step, model, d, t)),
        smoothed_model=jax.jit(lambda d, t: objective(real.engine.step, smoothed(model, smoothing), d, t)),
    )
    grads = {name: jax.jit(jax.grad(fns[name], argnums=1)) for name in ("custom", "real")}
    return soft, data, fns, grads


def central_difference(f, data, torque):
    e = np.eye(torque.shape[0]) * FD_STEP
    return np.array([(f(data, torque + d) - f(data, torque - d)) / (2 * FD_STEP) for d in e])


def test_the_forward_is_the_real_model(setup):
    soft, data, fns, _ = setup
    torque = jnp.full(18, 0.01)
    assert bool(jnp.all(soft.engine.foot_contact(data)))  # the case where smoothing matters
    assert float(fns["custom"](data, torque)) == float(fns["real"](data, torque))


def test_the_gradient_is_the_smoothed_models_finite_difference(setup):
    _, data, fns, grads = setup
    torque = jnp.full(18, 0.01)
    g = np.asarray(grads["custom"](data, torque))
    fd_smooth = central_difference(fns["smoothed_model"], data, torque)
    scale = np.max(np.abs(fd_smooth))
    assert np.max(np.abs(g - fd_smooth)) < FD_RTOL * scale
    # ... and not the real model's: on the ground the softer contact changes the sensitivities
    exact = np.asarray(grads["real"](data, torque))
    fd_real = central_difference(fns["real"], data, torque)
    assert np.max(np.abs(exact - fd_real)) < FD_RTOL * np.max(np.abs(fd_real))
    assert np.max(np.abs(g - exact)) > 0.1 * np.max(np.abs(exact))


def test_without_contact_the_smoothed_gradient_is_the_real_one(setup):
    """The torso lifted 0.3 m (the step recomputes kinematics and contacts from qpos): no foot
    near the floor, and the smoothing touches only the contact pairs."""
    _, data, _, grads = setup
    lifted = data.replace(qpos=data.qpos.at[2].add(0.3))
    torque = jnp.full(18, 0.01)
    np.testing.assert_allclose(
        grads["custom"](lifted, torque), grads["real"](lifted, torque), rtol=1e-12, atol=0
    )


def test_refused_where_there_is_no_gradient():
    with pytest.raises(ValueError, match="HexapodSim.backward"):
        HexapodSim(engine="mujoco", backward=ContactSmoothing())
    from hexapod_mjx.training.tune import TuneConfig

    with pytest.raises(ValueError, match="TuneConfig.backward"):
        TuneConfig(method="cmaes", backward="smoothed")
    with pytest.raises(ValueError, match="ContactSmoothing.timeconst"):
        ContactSmoothing(timeconst=0.0)


def test_the_es_reference_of_a_quadratic_is_its_gradient():
    """`gradient_quality.es_gradient` on L(u) = 1/2 u'Au + b'u (antithetic pairs: the even part
    cancels, so the estimate is unbiased for any sigma): its cosine to A u + b nears 1 with many
    pairs, and each half agrees with the whole."""
    from types import SimpleNamespace

    from hexapod_mjx.benchmarks.gradient_quality import cosine, es_gradient

    rng = np.random.default_rng(1)
    a = rng.normal(size=(6, 6))
    a = a @ a.T
    b = rng.normal(size=6)

    def evaluate(candidates, _starts):
        return {"loss": 0.5 * jnp.einsum("pi,ij,pj->p", candidates, a, candidates) + candidates @ b}

    tuner = SimpleNamespace(objective=SimpleNamespace(evaluate=evaluate))
    u = jnp.asarray(rng.normal(size=6))
    whole, half_a, half_b = es_gradient(tuner, u, None, 4096, 0.3, jax.random.PRNGKey(0))
    exact = np.asarray(a @ u + b)
    assert cosine(whole, exact) > 0.98
    assert cosine(half_a, exact) > 0.95 and cosine(half_b, exact) > 0.95
    assert np.isnan(cosine(np.zeros(6), exact))


def test_the_true_gradients_cosine_follows_from_the_halves_agreement(tmp_path):
    """`true_gradient_cosine`: with halves g + n1 and g + n2 (independent noise, 2,000 dimensions)
    the whole (g + (n1 + n2) / 2) is at sqrt(2h / (1 + h)) to g, h the halves' cosine; the figure
    of a result draws."""
    from hexapod_mjx.benchmarks.gradient_quality import cosine, plot_gradient_quality, true_gradient_cosine

    rng = np.random.default_rng(0)
    g = rng.normal(size=2000)
    for noise in (0.5, 1.0, 2.0):
        n1, n2 = noise * rng.normal(size=(2, 2000))
        h = cosine(g + n1, g + n2)
        assert true_gradient_cosine(h) == pytest.approx(cosine(g + (n1 + n2) / 2, g), abs=0.02)
    rows = [
        {"seconds": 2.0, "robots": 4, "backward": "exact", "cosine_to_es": 0.1},
        {"seconds": 4.0, "robots": 4, "backward": "exact", "cosine_to_es": 0.2},
        {"seconds": 2.0, "robots": 4, "backward": "es_reference", "es_half_cosine": 0.3},
    ]
    plot_gradient_quality({"rows": rows, "dimension": 19, "pairs": 8, "sigma": 0.1}, str(tmp_path / "q.png"))
    assert (tmp_path / "q.png").stat().st_size > 1000
