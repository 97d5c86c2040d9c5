"""Why the horizon gradient is a hand-written adjoint: the same objective in JAX and CasADi.

Times one value + gradient of Phi (D criterion, paper noise, q = 0.015 m^2/s^3) for 3 x 2 x 12 and
10 x 10 x 12 (vessels x targets x steps) with our numpy adjoint, JAX (jit of value_and_grad) and
CasADi (an SX graph and its gradient), with each library's one-off costs (import, tracing and
compiling, building the graph), checks that the gradients agree, and solves the problem (speed
limits only, from every vessel holding still) with CasADi's IPOPT, exact Hessians or L-BFGS.
JAX and CasADi are not project dependencies:

    pip install "jax[cpu]" casadi
    OPENBLAS_NUM_THREADS=1 python bench/horizon_ad.py numpy|jax|casadi|ipopt|ipopt-lbfgs
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np

from mission_planner.formation import NoiseModel
from mission_planner.formation.pcrlb import constant_velocity_model, horizon_objective_and_gradient

NOISE = NoiseModel()
PROCESS_NOISE = 0.015
STEP_S = 10.0
STEPS = 12
SIZES = ((3, 2), (10, 10))


def case(n: int, m: int, seed: int = 0) -> tuple[np.ndarray, ...]:
    """(paths (K, n, 2), tracks (K + 1, m, 2), depth (m,), covariance (m, 4, 4))."""
    rng = np.random.default_rng(seed)
    half = 60.0 * np.sqrt(m)
    velocity = rng.normal(0.0, 1.0, (m, 2))
    steps = np.arange(STEPS + 1)[:, None, None]
    tracks = rng.uniform(-half, half, (m, 2))[None] + STEP_S * steps * velocity[None]
    covariance = np.array([np.diag([4.0, 4.0, 0.1, 0.1])] * m)
    paths = rng.uniform(-half, half, (STEPS, n, 2))
    return paths, tracks, np.full(m, 50.0), covariance


def median_time(call: Callable[[], object], repeat: int = 50) -> float:
    call()
    times = []
    for _ in range(repeat):
        started = time.perf_counter()
        call()
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def ours(paths: np.ndarray, tracks: np.ndarray, depth: np.ndarray, covariance: np.ndarray):
    return horizon_objective_and_gradient(
        paths, tracks, depth, covariance, NOISE, step_s=STEP_S, process_noise=PROCESS_NOISE
    )


def measure_numpy() -> None:
    for n, m in SIZES:
        arguments = case(n, m)
        per = median_time(lambda arguments=arguments: ours(*arguments))
        print(f"numpy adjoint {n}x{m}x{STEPS}: value+grad {per * 1e3:.3f} ms")


def measure_jax() -> None:
    started = time.perf_counter()
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    import_s = time.perf_counter() - started
    F, Q = (jnp.asarray(a) for a in constant_velocity_model(STEP_S, PROCESS_NOISE))

    def phi(paths, tracks, depth, covariance):
        u = tracks[1:, None, :, :] - paths[:, :, None, :]
        r = jnp.sqrt(jnp.sum(u * u, -1) + depth**2)
        s = NOISE.sigma * (1.0 + NOISE.eta * r**NOISE.gamma)
        M = jnp.einsum("knm,knma,knmb->kmab", 1.0 / (s * s * r * r), u, u)
        P, total = covariance, 0.0
        for k in range(paths.shape[0]):
            J = jnp.linalg.inv(F @ P @ F.T + Q).at[:, :2, :2].add(M[k])
            P = jnp.linalg.inv(J)
            total = total - jnp.sum(jnp.linalg.slogdet(P[:, :2, :2])[1])
        return total

    value_and_grad = jax.jit(jax.value_and_grad(phi))
    for n, m in SIZES:
        arguments = [jnp.asarray(a) for a in case(n, m)]
        started = time.perf_counter()
        value_and_grad(*arguments)[1].block_until_ready()
        compile_s = time.perf_counter() - started
        per = median_time(lambda a=arguments: value_and_grad(*a)[1].block_until_ready())
        gradient = np.asarray(value_and_grad(*arguments)[1])
        expected = ours(*[np.asarray(a) for a in arguments])[1]
        error = np.max(np.abs(gradient - expected)) / np.max(np.abs(expected))
        print(
            f"jax    {n}x{m}x{STEPS}: import {import_s:.2f} s, trace+compile {compile_s:.2f} s, "
            f"value+grad {per * 1e3:.3f} ms; gradient vs ours {error:.1e}"
        )


def casadi_objective(ca, n: int, m: int):
    """(x, parameters, Phi) as CasADi SX: x the paths, parameters tracks, P(0) and depths."""
    F, Q = constant_velocity_model(STEP_S, PROCESS_NOISE)
    x = ca.SX.sym("x", STEPS * n * 2)
    tracks = ca.SX.sym("tracks", (STEPS + 1) * m * 2)
    covariance = ca.SX.sym("P0", m * 16)
    depth = ca.SX.sym("depth", m)
    total = 0
    for j in range(m):
        P = ca.reshape(covariance[16 * j : 16 * j + 16], 4, 4)
        for k in range(STEPS):
            Y = ca.inv(ca.mtimes([F, P, F.T]) + Q)
            qx, qy = tracks[((k + 1) * m + j) * 2], tracks[((k + 1) * m + j) * 2 + 1]
            M = ca.SX.zeros(2, 2)
            for i in range(n):
                ux, uy = qx - x[(k * n + i) * 2], qy - x[(k * n + i) * 2 + 1]
                r2 = ux * ux + uy * uy + depth[j] ** 2
                s = NOISE.sigma * (1.0 + NOISE.eta * ca.sqrt(r2))
                M = M + (
                    ca.vertcat(ca.horzcat(ux * ux, ux * uy), ca.horzcat(ux * uy, uy * uy))
                    / (s * s * r2)
                )
            P = ca.inv(Y + ca.vertcat(ca.horzcat(M, ca.SX.zeros(2, 2)), ca.SX.zeros(2, 4)))
            total = total - ca.log(P[0, 0] * P[1, 1] - P[0, 1] * P[1, 0])
    return x, ca.vertcat(tracks, covariance, depth), total


def measure_casadi(solver: str | None) -> None:
    started = time.perf_counter()
    import casadi as ca

    import_s = time.perf_counter() - started
    for n, m in SIZES:
        paths, tracks, depth, covariance = case(n, m)
        values = np.concatenate([tracks.ravel(), covariance.reshape(m, 16).ravel(), depth])
        started = time.perf_counter()
        x, parameters, total = casadi_objective(ca, n, m)
        function = ca.Function("fg", [x, parameters], [total, ca.gradient(total, x)])
        build_s = time.perf_counter() - started
        if solver is None:
            per = median_time(lambda f=function, p=paths, v=values: f(p.ravel(), v))
            gradient = np.array(function(paths.ravel(), values)[1]).ravel()
            expected = ours(paths, tracks, depth, covariance)[1].ravel()
            error = np.max(np.abs(gradient - expected)) / np.max(np.abs(expected))
            print(
                f"casadi {n}x{m}x{STEPS}: import {import_s:.2f} s, graph+gradient {build_s:.2f} s "
                f"({function.n_nodes()} nodes), value+grad {per * 1e3:.3f} ms; gradient vs ours "
                f"{error:.1e}"
            )
            continue
        start = ca.SX.sym("start", 2 * n)
        columns = ca.reshape(x, 2, STEPS * n)
        legs = []
        for k in range(STEPS):
            for i in range(n):
                before = start[2 * i : 2 * i + 2] if k == 0 else columns[:, (k - 1) * n + i]
                leg = columns[:, k * n + i] - before
                legs.append(ca.dot(leg, leg))
        options = {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-8}
        if solver == "ipopt-lbfgs":
            options["ipopt.hessian_approximation"] = "limited-memory"
        started = time.perf_counter()
        nlp = {
            "x": x,
            "p": ca.vertcat(parameters, start),
            "f": -total / (STEPS * m),
            "g": ca.vertcat(*legs),
        }
        ipopt = ca.nlpsol("ipopt", "ipopt", nlp, options)
        setup_s = time.perf_counter() - started
        hold = np.broadcast_to(paths[0], (STEPS, n, 2)).ravel()
        arguments = {"p": np.concatenate([values, paths[0].ravel()]), "lbg": 0.0, "ubg": 25.0**2}
        started = time.perf_counter()
        solution = ipopt(x0=hold, **arguments)
        solve_s = time.perf_counter() - started
        started = time.perf_counter()
        ipopt(x0=solution["x"], lam_g0=solution["lam_g"], **arguments)
        again_s = time.perf_counter() - started
        print(
            f"{solver} {n}x{m}x{STEPS}: set-up {build_s + setup_s:.2f} s, solve {solve_s:.3f} s "
            f"({ipopt.stats()['iter_count']} iterations, Phi {-float(solution['f']) * STEPS * m:.4f}),"
            f" again from its answer {again_s:.3f} s"
        )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "measurement",
        nargs="?",
        default="numpy",
        choices=("numpy", "jax", "casadi", "ipopt", "ipopt-lbfgs"),
    )
    which = parser.parse_args().measurement
    try:
        if which == "numpy":
            measure_numpy()
        elif which == "jax":
            measure_jax()
        elif which == "casadi":
            measure_casadi(None)
        else:
            measure_casadi(which)
    except ModuleNotFoundError as exc:
        raise SystemExit(f'{exc.name} is not installed: pip install "jax[cpu]" casadi') from None


if __name__ == "__main__":
    main()
