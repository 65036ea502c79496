"""Diagnostic: is the PINN's error an optimisation failure or a property of the loss itself?

Fit the paper's network to the closed-form T directly (supervised, on the training grid and its images
under Phi, where the PINN loss evaluates T_hat), then measure that network's PINN loss and test error;
then run the PINN's own LM from it and watch loss and error. If LM lowers the loss while the error
grows, the loss does not pin T down on the domain and more iterations cannot reach the paper's numbers.

    python benchmarks/diagnose_loss_vs_error.py --problem bp1 --seeds 4
"""

from __future__ import annotations

import argparse

import numpy as np
import scipy.optimize
import torch

from problems import get_problem
from solvers import build_solver
from solvers.base import Solution, Status
from solvers.levenberg_marquardt import from_jacobian, levenberg_marquardt
from solvers.network import as_numpy_map
from suite.evaluation import score


def supervised_fit(architecture, points: np.ndarray, target: np.ndarray, theta0: np.ndarray) -> np.ndarray:
    x = torch.as_tensor(points)

    def residual(theta: np.ndarray) -> np.ndarray:
        out = architecture.forward(torch.as_tensor(theta)[None], x)[0].numpy()
        return (out - target).ravel()

    def jacobian(theta: np.ndarray) -> np.ndarray:
        return torch.func.jacfwd(lambda t: architecture.forward(t[None], x)[0].reshape(-1))(
            torch.as_tensor(theta)
        ).numpy()

    result = scipy.optimize.least_squares(residual, theta0, jac=jacobian, method="lm", max_nfev=300, xtol=1e-15)
    return result.x


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--problem", default="bp1")
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--iterations", type=int, default=2000)
    args = parser.parse_args()
    problem = get_problem(args.problem)
    solver = build_solver("pinn-single", {"max_iterations": str(args.iterations)})
    architecture = solver.architecture(problem)
    stage = solver.build_stage(problem, problem.box)
    dT0 = torch.as_tensor(solver.target_jacobian(problem))
    residual = solver.residual_function(problem, stage, architecture, dT0)
    jacobian = solver.jacobian_function(problem, stage, architecture, dT0)
    M = stage.points
    fit_points = stage.inputs[: 2 * M].numpy()
    target = problem.reference_T(fit_points)

    def report(label: str, theta: np.ndarray) -> None:
        loss = float((residual(torch.as_tensor(theta)[None], torch.arange(1)) ** 2).sum())
        solution = Solution(seed=0, status=Status.OK, T_hat=as_numpy_map(architecture, theta))
        errors = score(problem, solution)
        print(f"  {label:28s} PINN loss {loss:.3e}   test Linf T1 {errors['T1_Linf']:.3e}  T2 {errors['T2_Linf']:.3e}")

    for seed in range(args.seeds):
        print(f"seed {seed}:")
        theta = supervised_fit(architecture, fit_points, target, architecture.initial_parameters(seed))
        report("supervised fit to T", theta)
        for iterations in (10, 100, args.iterations):
            options = build_solver("pinn-single", {"max_iterations": str(iterations)}).lm
            result = levenberg_marquardt(torch.as_tensor(theta)[None], from_jacobian(jacobian), options)
            report(f"then {iterations} PINN LM iterations", result.theta[0])


if __name__ == "__main__":
    main()
