"""``obsbench observe``: simulate the observer z+ = A z + b(y), x_hat = T_hat^-1(z) with a trained or loaded T_hat."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from problems import get_problem
from solvers import build_solver
from solvers.network import NetworkMap, as_numpy_map, load_networks, save_networks
from suite.cli.common import working
from suite.core import config
from suite.core.errors import ConfigError, ObsbenchError
from suite.core.linearization import check_assumptions
from suite.core.seeds import repeat_seeds
from suite.decoder import fit_decoder
from suite.experiment import Experiment
from suite.filter_kinds import FILTER_TITLES
from suite.kalman import filter_study, run_filter
from suite.observer import NewtonOptions, convergence_study, estimation_error, run_observer, settle_steps


def _parse_state(text: str, n: int) -> np.ndarray:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != n or not all(np.isfinite(values)):
        raise ConfigError(f"--initial-state must be {n} finite numbers separated by commas, got {text!r}")
    return np.array(values)


def _observer_map(args: argparse.Namespace, problem):
    """T_hat from --load (a saved network) or by training --solver on the first repeat's seed."""
    if args.load:
        architecture, parameters, seeds, metadata = load_networks(args.load)
        if architecture.n != problem.n:
            raise ConfigError(
                f"{args.load} holds networks for n = {architecture.n}; {problem.name!r} has n = {problem.n}"
            )
        if args.index >= len(parameters):
            raise ConfigError(f"--index {args.index} is out of range: {args.load} holds {len(parameters)} networks")
        if metadata.get("problem") not in (None, problem.name, problem.name.removesuffix("-bb")):
            raise ConfigError(f"{args.load} was trained on {metadata['problem']!r}, not on {problem.name!r}")
        return as_numpy_map(architecture, parameters[args.index]), f"loaded-{int(seeds[args.index])}"
    if not args.solver:
        raise ConfigError("observe needs --solver NAME (to train T_hat) or --load NPZ (a saved network)")
    solver = build_solver(args.solver, config.parse_assignments(args.set))
    solver.check_problem(problem)
    check_assumptions(problem).require()
    (seed,) = repeat_seeds(args.seed, problem.name, solver.name, 1)
    (solution,) = solver.solve(problem, [seed])
    from suite.map_check import checked

    solution = checked(problem, solution)  # a map of the wrong shape is refused with why, not an IndexError later
    if not solution.status.usable:
        raise ObsbenchError(f"training failed for seed {seed}: {solution.status.value}: {solution.message}")
    if args.save_networks:
        if not isinstance(solution.T_hat, NetworkMap):
            raise ConfigError(f"--save-networks needs a network solver; {solver.name!r} does not train one")
        mapping = solution.T_hat
        save_networks(args.save_networks, mapping.architecture, mapping.params[None], [seed], problem=problem.name)
    # the settings that differ from the defaults, as in a results file's name: two settings, two records
    settings = tuple(sorted(config.parse_assignments(args.set).items()))
    slug = Experiment(problem.name, solver.name, 1, args.seed, settings).slug
    return solution.T_hat, slug if not type(solver).stochastic else f"{slug}-seed{seed}"


DEFAULT_OUT = Path("runs") / "observer"  # not reports/<profile>/observer/, which the pipeline owns (DVC deletes it)


def _format_state(values) -> str:
    return "(" + ", ".join(f"{float(v):g}" for v in values) + ")"


def command_observe(args: argparse.Namespace) -> int:
    problem = get_problem(args.problem)
    if args.initial_state:
        start = _parse_state(args.initial_state, problem.n)
        if not args.outside_domain and not problem.box.contains(start):
            raise ConfigError(
                f"--initial-state {_format_state(start)} lies outside the domain {problem.box.text()}, where "
                "the maps are fitted and the observer's guarantees hold; give a state inside it, or add "
                "--outside-domain to run from it anyway"
            )
    elif problem.observer_initial_state:
        start = np.array(problem.observer_initial_state, dtype=np.float64)
    else:
        raise ConfigError(f"problem {problem.name!r} has no default observer experiment; give --initial-state")
    options = NewtonOptions(max_iterations=args.newton_max_iterations, restarts_per_axis=args.restarts)
    with working(f"building {args.solver}'s map of {problem.name}"):
        T_hat, label = _observer_map(args, problem)
    analytic_start = np.array(problem.observer_analytic_start) if problem.observer_analytic_start else None
    noise = {"noise": args.noise, "noise_seed": args.noise_seed}
    with working("fitting the decoder and running the observer"):
        decoder = fit_decoder(T_hat, problem.box) if args.inverse != "newton" else None
        run = run_observer(
            problem, T_hat, start[None], args.steps, analytic_start=analytic_start, options=options, **noise
        )
    records = run.records()
    decoded = None
    if decoder is not None:
        decoded = run_observer(problem, T_hat, start[None], args.steps, exact_reference=False, decoder=decoder, **noise)
        for i in range(problem.n):
            records[f"x_decoder{i + 1}"] = decoded.x_hat[:, 0, i]
        records["error_decoder"] = decoded.error[:, 0]
    filters = {kind: run_filter(problem, kind, start[None], args.steps, **noise) for kind in args.filter or ()}
    for kind, filtered in filters.items():
        for i in range(problem.n):
            records[f"x_{kind}{i + 1}"] = filtered.x_hat[:, 0, i]
        records[f"error_{kind}"] = estimation_error(filtered.x_hat, filtered.x)[:, 0]
    start_text = ",".join(f"{float(v):g}" for v in start)
    restarts = f"_restarts={args.restarts}" if args.restarts else ""
    noisy = f"_noise={args.noise:g}_seed={args.noise_seed}" if args.noise else ""
    inverse = f"_inverse={args.inverse}" if args.inverse != "newton" else ""
    name = f"{problem.name}_{label}_x0={start_text}_steps={args.steps}{restarts}{noisy}{inverse}.csv"
    out = Path(args.out) if args.out else DEFAULT_OUT / name
    out.parent.mkdir(parents=True, exist_ok=True)
    records.to_csv(out, index=False)

    def settle(estimate=None, observed=run) -> str:
        step = int(observed.settle_step(estimate=estimate)[0])
        return "never" if step < 0 else str(step)

    steps_inverted = max(args.steps, 1)

    inverted_by = {"newton": options.name, "decoder": f"{options.name} beside a learned decoder",
                   "both": f"{options.name} and a learned decoder"}[args.inverse]  # fmt: skip
    print(
        f"{problem.name} observer with {label} ({inverted_by}): x(0) = {_format_state(start)}, z(0) = 0, "
        f"{args.steps} steps"
        + (f", noise {args.noise:g} on y (seed {args.noise_seed})" if args.noise else "")
        + f" -> {out}"
    )
    print(
        f"  Newton-T_hat: final error {run.error[-1, 0]:.3e}, settles below 1e-3 after step {settle()}; "
        f"Newton iterations max {int(run.newton_iterations.max())}, "
        f"{int((~run.newton_converged).sum())} steps not converged "
        f"(largest residual {float(run.newton_residual.max()):.2e}); "
        f"{1e6 * run.inverse_seconds / steps_inverted:.0f} us per step"
    )
    if decoded is not None:
        print(
            f"  decoder-T_hat (a learned inverse of T_hat): final error {decoded.error[-1, 0]:.3e}, settles below "
            f"1e-3 after step {settle(observed=decoded)}; largest |T_hat(x_hat) - z| "
            f"{float(decoded.newton_residual.max()):.2e}; {1e6 * decoded.inverse_seconds / steps_inverted:.0f} us "
            "per step"
        )
    if run.x_exact_newton is not None:
        print(f"  Newton-exact-T (same z): settles after step {settle(run.x_exact_newton)}")
    if run.x_analytic is not None:
        print(
            f"  analytic T^-1 observer (x_hat(0) = {_format_state(problem.observer_analytic_start)}): "
            f"settles after step {settle(run.x_analytic)}"
        )
    for kind, filtered in filters.items():
        error = estimation_error(filtered.x_hat, filtered.x)
        step = int(settle_steps(error)[0])
        print(
            f"  {FILTER_TITLES[kind]} (x_hat(0) = 0, prediction from y up to t-1): final error {error[-1, 0]:.3e}, "
            f"settles below 1e-3 after step {'never' if step < 0 else step}"
        )
    if args.grid:
        for kind in filters:
            with working(f"{FILTER_TITLES[kind]} from a {args.grid}^{problem.n} grid"):
                fraction = filter_study(problem, kind, points_per_axis=args.grid, horizon=args.horizon).fraction
            print(f"  {FILTER_TITLES[kind]} from the same grid: {fraction:.1%} settle below 1e-3")
        inverses = {"newton": None, "decoder": decoder} if args.inverse == "both" else {args.inverse: decoder}
        for inverse_name, inverse in inverses.items():
            with working(f"the observer from a {args.grid}^{problem.n} grid, {inverse_name} inverse"):
                study = convergence_study(
                    problem, T_hat, points_per_axis=args.grid, horizon=args.horizon, options=options, decoder=inverse
                ).as_dict()
            exact = study["exact_T_converged_fraction"]
            print(
                f"  from a {args.grid}^{problem.n} grid of initial states over the domain "
                f"(z(0) = 0, {args.horizon} steps, {inverse_name} inverse): "
                f"{study['converged_fraction']:.1%} settle below 1e-3"
                + ("" if exact is None else f" (exact T: {exact:.1%})")
                + (
                    f"; {study['system_non_finite']} trajectories where the system itself leaves Phi's domain are "
                    "left out"
                    if study["system_non_finite"]
                    else ""
                )
            )
    return 0
