"""Model evaluation speed: ``lambert+blinn-phong*fresnel`` and its Jacobian over the 1.1 million
valid direction pairs of a MERL table x 3 channels, jitted JAX (float64) against NumPy, in one
process.  Run: ``python benchmarks/bench_models.py``."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import numpy_reference as ref
from _common import SPEC, TRUTH, best_of

import fitter  # noqa: F401  (enables float64)
from fitter.io import merl
from fitter.models import parse_model


def main():
    wi, wo = merl.table_directions()
    ok = (wi[:, 2] > 1e-6) & (wo[:, 2] > 1e-6)
    wi, wo = wi[ok], wo[ok]
    n = len(wi)
    model = parse_model(SPEC)
    p = {k: jnp.asarray(v) for k, v in TRUTH.items()}
    theta = np.concatenate([TRUTH["kd"], TRUTH["ks"], [TRUTH["rough"]], TRUTH["eta"], TRUTH["k"]])
    jwi, jwo = jnp.asarray(wi), jnp.asarray(wo)

    value = jax.jit(model.__call__)
    jac = jax.jit(jax.jacfwd(lambda q: model(q, jwi, jwo)))
    jax.block_until_ready(value(p, jwi, jwo))
    jax.block_until_ready(jac(p))
    t_val, v_jax = best_of(lambda: jax.block_until_ready(value(p, jwi, jwo)))
    t_jac, _ = best_of(lambda: jax.block_until_ready(jac(p)))
    t_np_val, v_np = best_of(lambda: ref.rho(theta, wi, wo))
    t_np_jac, _ = best_of(lambda: ref.jacobian_fd(theta, wi, wo), repeat=1)
    assert np.allclose(np.asarray(v_jax), v_np, rtol=1e-10, atol=1e-300), "implementations disagree"

    # what the fit actually runs per iteration: fused normal equations J^T J, J^T r (no stored J)
    from _common import table

    from fitter.fit.engine import prepare, start_point
    from fitter.fit.problem import build_problem
    from fitter.fit.solvers import normal_equations_jit

    m = table()
    v, mdl, loss, layout, guess = prepare(m, SPEC, "ngan", None, None, (), 0)
    prob = build_problem(v, mdl, loss, layout)
    u = jnp.asarray(start_point(layout, guess))
    jax.block_until_ready(normal_equations_jit(prob, u))
    t_ne, _ = best_of(lambda: jax.block_until_ready(normal_equations_jit(prob, u)))

    print(f"{n:,} direction pairs x 3 channels, {SPEC} (13 parameters), float64, "
          f"{jax.device_count()} {jax.devices()[0].platform} device(s)")
    print(f"{'':42}{'JAX jit':>12}{'NumPy':>12}{'ratio':>9}")
    print(f"{'value rho':42}{t_val * 1e3:10.1f}ms{t_np_val * 1e3:10.1f}ms{t_np_val / t_val:8.1f}x")
    print(f"{'value + Jacobian (jacfwd vs forward diff.)':42}{(t_val + t_jac) * 1e3:10.1f}ms"
          f"{t_np_jac * 1e3:10.1f}ms{t_np_jac / (t_val + t_jac):8.1f}x")
    print(f"{'normal equations pass (fit iteration)':42}{t_ne * 1e3:10.1f}ms{t_np_jac * 1e3:10.1f}ms"
          f"{t_np_jac / t_ne:8.1f}x")


if __name__ == "__main__":
    main()
