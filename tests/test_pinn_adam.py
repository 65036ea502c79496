"""The Adam-trained PINN baseline (solvers/pinn_adam.py): it descends, its seeds are independent of the batch,
its gradient is the loss's, and bad settings are refused by name."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from problems import get_problem
from solvers import build_solver
from suite.core.errors import ConfigError
from suite.core.seeds import repeat_seeds

SETTINGS = {"max_iterations": "40", "schedule_of": "single", "train_points": "6"}


def test_adam_decreases_the_loss_of_every_seed():
    problem = get_problem("bp1")
    seeds = repeat_seeds(0, "bp1", "pinn-adam", 4)
    solver = build_solver("pinn-adam", SETTINGS)
    start = build_solver("pinn-adam", {**SETTINGS, "max_iterations": "1", "learning_rate": "1e-12"})
    initial = [s.stats["loss"] for s in start.solve(problem, seeds)]  # one negligible step: the initial loss
    trained = solver.solve(problem, seeds)
    final = [s.stats["loss"] for s in trained]
    longer = [s.stats["loss"] for s in build_solver("pinn-adam", {**SETTINGS, "max_iterations": "200"}).solve(
        problem, seeds
    )]  # fmt: skip
    # Adam moves each parameter by at most about the learning rate per step (1e-2 decaying to 1e-4): 40
    # steps take a quarter off the loss at least (measured: 0.37 to 0.63 of it), 200 steps more still
    assert all(np.isfinite(final))
    assert all(f < 0.75 * i for f, i in zip(final, initial))
    assert all(f2 < f for f2, f in zip(longer, final))
    assert all(s.stats["iterations"] == 40 for s in trained)


def test_adam_seed_result_does_not_depend_on_its_batch():
    problem = get_problem("bp1")
    seeds = repeat_seeds(0, "bp1", "pinn-adam", 5)
    batch = build_solver("pinn-adam", {**SETTINGS, "batch_size": "5"}).solve(problem, seeds)
    alone = build_solver("pinn-adam", {**SETTINGS, "batch_size": "1"}).solve(problem, [seeds[3]])[0]
    assert np.array_equal(batch[3].parameters, alone.parameters)


def test_the_gradient_is_the_loss_gradient():
    # J^T r from the compiled kernel against autograd of the torch residual: both exact, so 1e-10 relative
    problem = get_problem("bp2")
    solver = build_solver("pinn-adam", SETTINGS)
    architecture = solver.architecture(problem)
    stage = solver.build_stage(problem, problem.box)
    dT0 = torch.as_tensor(solver.target_jacobian(problem))
    kernel = solver.loss_kernel(problem, stage, architecture, dT0)
    theta = torch.as_tensor(np.stack([architecture.initial_parameters(s) for s in (1, 2)]))
    rows = torch.arange(2)
    r, gradient = kernel.residual_and_gradient(theta, rows)
    residual = solver.residual_function(problem, stage, architecture, dT0)
    leaf = theta.clone().requires_grad_(True)
    (0.5 * (residual(leaf, rows) ** 2).sum()).backward()
    np.testing.assert_allclose(gradient.numpy(), leaf.grad.numpy(), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(r.numpy(), residual(theta, rows).detach().numpy(), rtol=0, atol=1e-13)


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("learning_rate", "0", "learning_rate must be a finite number > 0"),
        ("learning_rate_final", "inf", "learning_rate_final must be a finite number > 0"),
        ("beta2", "1", r"beta2 must be in \[0, 1\)"),
        ("schedule_of", "spiral", "schedule_of must be one of greedy, single"),
    ],
)
def test_bad_adam_settings_are_refused_by_name(key, value, message):
    with pytest.raises(ConfigError, match=message):
        build_solver("pinn-adam", {key: value})
