"""Why tuning stops near 0.34 m on ``robust_circle.toml``: the saturated transient's floor.

On the held-out draws of ``nonholo tune --draws 50 --held-out 100`` (samples 50..149 of seed 0;
every step recorded, 20 s), this script computes the CVaR(90 %) and the mean of the RMS position
error, and the share of the integral of the squared error made before 2 s, of

* each robust torque law with its shipped gains and with the gains ``nonholo tune`` found
  (``TUNED``: the 10-generation runs of docs/robustness.md),
* an *oracle*: backstepping whose model is each draw's true plant (mass, inertia, viscous and
  Coulomb friction), on the plant without the disturbance, under the same 2.5 N m saturation,
  with the shipped and with the tuned kinematic gains; and the same oracle without saturation,
* the *open-loop optimum*: for each draw, the wheel torques over the first ``--horizon`` seconds
  that minimise the integral of the squared position error under ``|tau_i| <= 2.5`` N m (no
  disturbance) and, relaxed, ``|tau_i| <= 3`` N m (the limit plus the disturbance bound: any
  delivered torque of the disturbed plant), found by L-BFGS-B on piecewise-constant torques
  (``--hold`` steps each) with the gradient of a discrete adjoint (explicit Euler at the
  scenario's 5 ms). The error after the horizon is counted as zero, so the RMS over 20 s is
  ``sqrt(J / 20)``. A local optimiser started from the shipped sliding-mode law's torques: it
  shows what perfect foresight buys, it does not prove a minimum. With ``--starts S`` each
  draw is optimised alone from S starts (the law's torques, zero torque, then seeded uniform
  ones in the box), the best kept per draw, and printed: each start's cost, the projected
  gradient's largest entry at its end (zero exactly at a KKT point of the box) and whether
  L-BFGS-B converged or hit ``--maxiter``: numerical evidence of the minimum, not a proof.
* :func:`nonholo.tune.reach_floor`, the proved (loose) bound of the acceleration limit.

It also checks its own dynamics: the Euler model driven by the sliding-mode law's delivered
torques plus the disturbance reproduces that run's position error (largest difference printed).

Usage::

    python benchmarks/tune_floor.py --figure docs/figures/robustness/tune_floor.png
    python benchmarks/tune_floor.py --quick      # 10 draws, 100 optimiser iterations
    python benchmarks/tune_floor.py --laws sliding_mode --limits 3 --starts 3 --maxiter 2000
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
from numba import njit
from scipy.optimize import minimize

from nonholo.controllers.backstepping import Backstepping
from nonholo.models.platform import Platform
from nonholo.montecarlo import stack_scenarios
from nonholo.tune import _Draws, cvar, load_tune, reach_floor, with_gains

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "robust_circle.toml"
PARAMS = ["k1", "k2", "ky", "k4"]
#: k1, k2, ky, k4 found by ``nonholo tune --params k1,k2,ky,k4 --generations 10 --draws 50``.
TUNED = {
    "sliding_mode": (2.91, 1.37, 6.54, 2.08),
    "robust_damping": (2.65, 0.977, 5.09, 73.1),
    "adaptive": (3.93, 1.11, 5.65, 6.83),
}


# ---------------------------------------------------------------------- the open-loop optimum
@njit(cache=True)
def _rate(x, u, m, inertia, fr, c, r, R, wc, F, J, B):  # pragma: no cover - compiled
    """Platform rate (Eq. (5)-(9), com_offset = 0) into F, its state Jacobian J, input matrix B."""
    th, v, w = x[2], x[3], x[4]
    tr, tl = np.tanh((v + R * w) / (r * wc)), np.tanh((v - R * w) / (r * wc))
    sr, sl = (1 - tr * tr) / (wc * r), (1 - tl * tl) / (wc * r)
    kv = 2 * fr / r**2
    b1 = kv * v + c * (tr + tl) / r  # Fbar, Platform.reduced_friction
    b2 = kv * R**2 * w + R * c * (tr - tl) / r
    F[0], F[1], F[2] = v * np.cos(th), v * np.sin(th), w
    F[3] = ((u[0] + u[1]) / r - b1) / m
    F[4] = (R * (u[0] - u[1]) / r - b2) / inertia
    J[0, 2], J[0, 3] = -v * np.sin(th), np.cos(th)
    J[1, 2], J[1, 3] = v * np.cos(th), np.sin(th)
    J[2, 4] = 1.0
    J[3, 3] = -(kv + c * (sr + sl) / r) / m
    J[3, 4] = -(c * R * (sr - sl) / r) / m
    J[4, 3] = -(R * c * (sr - sl) / r) / inertia
    J[4, 4] = -(kv * R**2 + R * R * c * (sr + sl) / r) / inertia
    B[3, 0] = B[3, 1] = 1 / (r * m)
    B[4, 0], B[4, 1] = R / (r * inertia), -R / (r * inertia)


@njit(cache=True)
def _cost(U, X0, P, p_r, h, hold, sub, geom, extra, grad, err):  # pragma: no cover - compiled
    """Per draw: J = h sum_k |p(t_k) - p_r(t_k)|^2, its gradient in U (discrete adjoint), e(t_k).

    ``U`` (N, nk, 2) is held ``hold`` output steps of ``h``; explicit Euler in ``sub``
    substeps of each; ``extra`` (N, K, 2) is added to the torque of output step k.
    """
    N, K = U.shape[0], p_r.shape[0] - 1
    M, hs = K * sub, h / sub
    r, R, wc = geom[0], geom[1], geom[2]
    cost = np.zeros(N)
    X = np.empty((M + 1, 5))
    F, u = np.empty(5), np.empty(2)
    J, B = np.zeros((5, 5)), np.zeros((5, 2))
    lam, nxt = np.empty(5), np.empty(5)
    for n in range(N):
        m, inertia, fr, c = P[n, 0], P[n, 1], P[n, 2], P[n, 3]
        X[0] = X0[n]
        for j in range(M):
            k = j // sub
            u[0], u[1] = U[n, k // hold, 0] + extra[n, k, 0], U[n, k // hold, 1] + extra[n, k, 1]
            _rate(X[j], u, m, inertia, fr, c, r, R, wc, F, J, B)
            X[j + 1] = X[j] + hs * F
        for k in range(K + 1):
            ex, ey = X[k * sub, 0] - p_r[k, 0], X[k * sub, 1] - p_r[k, 1]
            err[n, k] = np.sqrt(ex * ex + ey * ey)
            cost[n] += h * (ex * ex + ey * ey)
        lam[:] = 0.0
        lam[0], lam[1] = 2 * h * (X[M, 0] - p_r[K, 0]), 2 * h * (X[M, 1] - p_r[K, 1])
        grad[n] = 0.0
        for j in range(M - 1, -1, -1):
            k = j // sub
            u[0], u[1] = U[n, k // hold, 0] + extra[n, k, 0], U[n, k // hold, 1] + extra[n, k, 1]
            _rate(X[j], u, m, inertia, fr, c, r, R, wc, F, J, B)
            for i in range(2):
                grad[n, k // hold, i] += hs * (B[3, i] * lam[3] + B[4, i] * lam[4])
            for i in range(5):
                nxt[i] = lam[i]
                for a in range(5):
                    nxt[i] += hs * J[a, i] * lam[a]
            lam[:] = nxt
            if j % sub == 0:
                lam[0] += 2 * h * (X[j, 0] - p_r[k, 0])
                lam[1] += 2 * h * (X[j, 1] - p_r[k, 1])
    return cost


def cost_and_gradient(u, X0, P, p_r, h, hold, geom, extra=None, sub=4):
    """Integral of the squared position error per draw, its gradient, and the error (N, K+1)."""
    N, K = X0.shape[0], p_r.shape[0] - 1
    U = np.ascontiguousarray(u, dtype=float).reshape(N, -1, 2)
    extra = np.zeros((N, K, 2)) if extra is None else np.ascontiguousarray(extra, dtype=float)
    grad, err = np.zeros_like(U), np.zeros((N, K + 1))
    cost = _cost(U, X0, P, p_r, h, hold, sub, np.asarray(geom, dtype=float), extra, grad, err)
    return cost, grad.reshape(-1), err


def open_loop_optimum(U0, X0, P, p_r, h, hold, geom, limit, maxiter, sub):
    """Locally optimal torques within ``|tau_i| <= limit``: (cost per draw, error (N, K+1))."""

    def fun(u):
        c, g, _ = cost_and_gradient(u, X0, P, p_r, h, hold, geom, sub=sub)
        return c.sum(), g

    start = np.clip(U0, -limit, limit).ravel()
    res = minimize(
        fun, start, jac=True, method="L-BFGS-B", bounds=[(-limit, limit)] * start.size,
        options={"maxiter": maxiter, "maxfun": 2 * maxiter, "ftol": 1e-12, "gtol": 1e-10},
    )  # fmt: skip
    cost, _, err = cost_and_gradient(res.x, X0, P, p_r, h, hold, geom, sub=sub)
    return cost, err, res


def projected_gradient(u, g, limit):
    """The projected gradient of a box-bounded problem: zero exactly at a KKT point."""
    return u - np.clip(u - g, -limit, limit)


def multistart_optimum(U0, X0, P, p_r, h, hold, geom, limit, maxiter, sub, starts, seed=0):
    """Each draw alone from ``starts`` starts: the law's torques, zero, then seeded uniform ones.

    Returns the best cost per draw, its error (N, K+1), and per start and draw the cost, the
    projected gradient's largest entry at the end, and whether L-BFGS-B reported convergence
    (not its iteration limit).
    """
    rng = np.random.default_rng(seed)
    N = X0.shape[0]
    U0 = np.clip(np.asarray(U0, dtype=float), -limit, limit)
    cost = np.full((starts, N), np.inf)
    pg = np.full((starts, N), np.inf)
    converged = np.zeros((starts, N), dtype=bool)
    best_err = np.zeros((N, p_r.shape[0]))
    for n in range(N):
        one = (X0[n : n + 1], P[n : n + 1])
        for s in range(starts):
            start = (
                U0[n] if s == 0 else np.zeros_like(U0[n]) if s == 1
                else rng.uniform(-limit, limit, U0[n].shape)
            )  # fmt: skip
            c, e, res = open_loop_optimum(
                start[None], *one, p_r, h, hold, geom, limit, maxiter, sub
            )
            _, g, _ = cost_and_gradient(res.x, *one, p_r, h, hold, geom, sub=sub)
            cost[s, n] = c[0]
            pg[s, n] = np.max(np.abs(projected_gradient(res.x, g, limit)))
            converged[s, n] = res.status == 0
            if c[0] <= cost[: s + 1, n].min():
                best_err[n] = e[0]
        print(
            f"    draw {n}: J per start {[f'{x:.6g}' for x in cost[:, n]]}, projected gradient "
            f"{[f'{x:.1e}' for x in pg[:, n]]}, converged {converged[:, n].tolist()}",
            flush=True,
        )
    return cost.min(axis=0), best_err, cost, pg, converged


# ---------------------------------------------------------------------- the closed loops
def _oracle(sc, kinematic, saturated: bool):
    p = sc.plant
    law = Backstepping(kinematic=kinematic, model=Platform(params=p.params, model=p.model), k4=10.0)
    plant = dataclasses.replace(p, disturbance=None, actuator=p.actuator if saturated else None)
    return dataclasses.replace(sc, plant=plant, controller=law)


def _errors(scenarios):
    res = stack_scenarios(scenarios).run()
    return res, np.hypot(res.e[..., 0], res.e[..., 1])


def main() -> None:
    """Run the cases and print the table (and write the figure)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--draws", type=int, default=50, help="search draws of the tuning run [50]")
    ap.add_argument("--held-out", type=int, default=100)
    ap.add_argument("--horizon", type=float, default=6.0, help="open-loop horizon (s) [6]")
    ap.add_argument("--hold", type=int, default=10, help="steps a torque is held [10]")
    ap.add_argument("--maxiter", type=int, default=400)
    ap.add_argument("--optimise", type=int, default=20, help="draws given the optimum [20]")
    ap.add_argument("--sub", type=int, default=2, help="Euler substeps of a 5 ms step [2]")
    ap.add_argument(
        "--starts",
        type=int,
        default=1,
        help="optimise each draw alone from this many starts (law, zero, random) [1: all at once]",
    )
    ap.add_argument(
        "--laws",
        default="sliding_mode,robust_damping,adaptive",
        help="closed loops to run (sliding_mode is needed for the optimum's start)",
    )
    ap.add_argument("--limits", default="2.5,3", help="torque boxes of the optimum: 2.5 and/or 3")
    ap.add_argument("--figure", type=Path)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    if args.quick:
        args.held_out, args.maxiter, args.optimise = 10, 100, 5
    rows: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]] = []  # name, RMS, error, t
    t0 = time.perf_counter()

    def add(name, t, err, T=20.0):
        rms = np.sqrt(np.trapezoid(err**2, t, axis=-1) / T)
        rows.append((name, rms, err, t))
        cum = np.cumsum(err**2, axis=-1)
        share = np.median(cum[:, np.searchsorted(t, 2.0)] / cum[:, -1])
        print(
            f"| {name} | {cvar(rms, 0.9):.4f} | {np.mean(rms):.4f} | {share:.3f} | "
            f"{time.perf_counter() - t0:.0f} |",
            flush=True,
        )

    print("| case | CVaR90 RMS (m) | mean RMS (m) | share of int e^2 before 2 s | at (s) |")
    print("|---|---:|---:|---:|---:|")
    laws, plans = {}, {}
    for law, tuned in TUNED.items():
        if law not in args.laws.split(","):
            continue
        plan = plans[law] = load_tune(
            SCENARIO, law, PARAMS, draws=args.draws, held_out=args.held_out
        )
        held = _Draws(plan, range(args.draws, args.draws + args.held_out))
        for label, values in (("shipped", plan.nominal), ("tuned", np.array(tuned))):
            res, err = _errors([with_gains(s, plan.gains, values) for s in held.scenarios])
            add(f"{law}, {label} gains", res.t, err)
            laws[law, label] = (res, err, held)
    res, err, held = laws["sliding_mode", "shipped"]
    S, t = held.scenarios, res.t
    kin_tuned = with_gains(
        S[0], plans["sliding_mode"].gains, np.array(TUNED["sliding_mode"])
    ).controller.kinematic
    for label, kin in (("shipped", S[0].controller.kinematic), ("sliding-mode tuned", kin_tuned)):
        _, e = _errors([_oracle(s, kin, True) for s in S])
        add(f"oracle backstepping, saturated, {label} k1, k2, ky", t, e)
    _, e = _errors([_oracle(s, S[0].controller.kinematic, False) for s in S])
    add("oracle backstepping, unsaturated, shipped k1, k2, ky", t, e)

    # the open-loop optimum from the sliding-mode law's delivered torques, on the draws where
    # that law's RMS is largest; the other draws keep the proved reach floor (CVaR is
    # monotone: a per-draw lower bound gives a lower bound of the CVaR)
    floor = np.stack([reach_floor(s, t) for s in S])
    hard = np.sort(np.argsort(np.sqrt(np.mean(err**2, axis=-1)))[-args.optimise :])
    p0 = S[0].plant.params
    geom = (float(p0.wheel_radius), float(p0.half_track), float(p0.coulomb_width))
    P = np.array([[S[k].plant.params.mass, S[k].plant.params.inertia, S[k].plant.params.friction,
                   S[k].plant.params.coulomb] for k in hard], dtype=float)  # fmt: skip
    X0 = np.array([[*S[k].q0, *S[k].V0] for k in hard], dtype=float)
    h = float(S[0].sim["dt"])
    K = round(args.horizon / h) // args.hold * args.hold
    p_r = S[0].reference.sample(h * np.arange(K + 1)).q_r[:, :2]
    d = np.stack([S[k].plant.disturbance(t[:K]) for k in hard])
    u_law = res.tau_motor[hard, :K].ravel()
    _, _, e_model = cost_and_gradient(u_law, X0, P, p_r, h, 1, geom, d, sub=args.sub)
    gap = np.abs(e_model - err[hard, : K + 1])
    print(
        f"model check: |e_Euler - e_law| max {gap.max():.2e} m, RMS {np.sqrt(np.mean(gap**2)):.2e} m"
    )
    U0 = res.tau_motor[hard, : K : args.hold]
    cases = {2.5: "2.5 N m, no disturbance", 3.0: "3 N m (limit + disturbance)"}
    for limit in (float(x) for x in args.limits.split(",")):
        label = cases[limit]
        if args.starts > 1:  # each draw alone, from several starts, to convergence
            _, e, cost, pg, conv = multistart_optimum(
                U0, X0, P, p_r, h, args.hold, geom, limit, args.maxiter, args.sub, args.starts
            )
            best = cost.min(axis=0)
            at = np.argmin(cost, axis=0)
            spread = (cost - best) / best
            print(
                f"  optimiser ({label}), {args.starts} starts a draw: converged "
                f"{conv.sum()} of {conv.size} runs; at each draw's best: projected gradient "
                f"max {pg[at, np.arange(best.size)].max():.2e}, converged "
                f"{conv[at, np.arange(best.size)].sum()} of {best.size} draws; start whose "
                f"result is best: {np.bincount(at, minlength=args.starts).tolist()}; cost above "
                f"the best per start, largest over draws: "
                f"{[f'{x:.1e}' for x in spread.max(axis=1)]}",
                flush=True,
            )
        else:
            _, e, opt = open_loop_optimum(
                U0, X0, P, p_r, h, args.hold, geom, limit, args.maxiter, args.sub
            )
            print(f"  optimiser ({label}): {opt.nit} iterations, {opt.message}", flush=True)
        full = floor.copy()
        full[hard] = 0.0
        full[hard, : K + 1] = e
        add(f"open-loop optimum, {label}, {len(hard)} hardest draws (else reach floor)", t, full)
    add("reach floor (proved)", t, floor)
    if args.figure is not None:
        _figure(rows, hard, args.figure)


def _figure(rows, hard, path: Path) -> None:
    """Median position error over the draws given the open-loop optimum, first 4 s."""
    from nonholo.results import atomic_write_bytes
    from nonholo.viz.plots import figure_png
    from nonholo.viz.style import new_figure

    fig, ax = new_figure(7.0, 4.2)
    for name, rms, err, t in rows:
        if ("tuned" in name and not name.startswith("sliding")) or "sliding-mode tuned" in name:
            continue
        keep = t <= 4.0
        ax.plot(t[keep], np.median(err[hard][:, keep], axis=0), lw=1.2,
                label=f"{name.replace(f', {len(hard)} hardest draws (else reach floor)', '')} "
                f"(CVaR90 {cvar(rms, 0.9):.3f} m)")  # fmt: skip
    ax.set_xlabel("t (s)")
    ax.set_ylabel(f"median position error of the {len(hard)} hardest draws (m)")
    ax.legend(fontsize=6)
    atomic_write_bytes(path, figure_png(fig))


if __name__ == "__main__":
    main()
