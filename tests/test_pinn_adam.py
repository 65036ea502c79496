"""The Adam-trained PINN baseline (solvers/pinn_adam.py), in the public codes' mini-batch recipe and in the
earlier full-batch one: it descends, its seeds are independent of the batch, its standardisation maps a network
there and back, its gradient is the loss's, and bad settings are refused by name."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from problems import get_problem
from solvers import build_solver
from suite.core.errors import ConfigError
from suite.core.seeds import repeat_seeds

SETTINGS = {"full_batch": "true", "max_iterations": "40", "schedule_of": "single", "train_points": "6"}
MINIBATCH = {"epochs": "300", "minibatch": "16", "learning_rate": "3e-2", "schedule_of": "single", "train_points": "8"}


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
        ("max_iterations", "50", "max_iterations has no effect on pinn-adam's mini-batch recipe"),
        ("lr_schedule", "step", "lr_schedule must be one of cosine, plateau"),
        ("validation_fraction", "1", r"validation_fraction must be in \(0, 1\)"),
        ("batch_seed", "-1", "batch_seed"),
    ],
)
def test_bad_adam_settings_are_refused_by_name(key, value, message):
    with pytest.raises(ConfigError, match=message):
        build_solver("pinn-adam", {key: value})


def _original_loss(solver, problem, parameters: np.ndarray) -> np.ndarray:
    """Each network's loss on the whole stage in the problem's own variables (not the recipe's scaled ones)."""
    architecture = solver.architecture(problem)
    stage = solver.build_stage(problem, problem.box)
    dT0 = torch.as_tensor(solver.target_jacobian(problem))
    kernel = solver.loss_kernel(problem, stage, architecture, dT0)
    r = kernel.residual(torch.as_tensor(parameters), torch.arange(len(parameters))).numpy()
    return np.sum(r * r, axis=1)


def test_minibatch_recipe_lowers_the_loss_in_the_original_variables():
    problem = get_problem("bp2")
    seeds = repeat_seeds(0, "bp2", "pinn-adam", 3)
    solver = build_solver("pinn-adam", MINIBATCH)
    architecture = solver.architecture(problem)
    initial = np.stack([architecture.initial_parameters(s) for s in seeds])
    trained = np.stack([s.parameters for s in solver.solve(problem, seeds)])
    before, after = _original_loss(solver, problem, initial), _original_loss(solver, problem, trained)
    # up to 300 epochs of 4 mini-batches from Glorot networks: measured 250x to 300x lower; a tenth at least
    assert np.all(np.isfinite(after)) and np.all(after < 0.1 * before)


def test_minibatch_seed_result_does_not_depend_on_its_batch():
    problem = get_problem("bp1")
    seeds = repeat_seeds(0, "bp1", "pinn-adam", 4)
    batch = build_solver("pinn-adam", {**MINIBATCH, "batch_size": "4"}).solve(problem, seeds)
    alone = build_solver("pinn-adam", {**MINIBATCH, "batch_size": "1"}).solve(problem, [seeds[2]])[0]
    assert np.array_equal(batch[2].parameters, alone.parameters)


def test_the_standardisation_maps_a_network_there_and_back():
    # learning rate 1e-300: every step moves a parameter by ~1e-300 only, so what comes back is the network mapped
    # into the scaled variables (first layer times s_x, last layer over s_T) and out again, exact to an ulp or two
    from solvers.pinn import LossRows
    from solvers.pinn_adam import AdamOptions, EpochOptions, standardised_adam

    problem = get_problem("bp2")
    solver = build_solver("pinn-adam", MINIBATCH)
    architecture = solver.architecture(problem)
    stage = solver.build_stage(problem, problem.box)
    theta = np.stack([architecture.initial_parameters(s) for s in (3, 4)])
    loss = LossRows(*stage.collocation(), stage.forcing.numpy(), np.asarray(problem.A),
                    solver.target_jacobian(problem), (1.0, 1.0, 0.0))  # fmt: skip
    epochs = EpochOptions(epochs=2, minibatch=16, lr_schedule="cosine", patience=20, validation_fraction=0.1)
    result = standardised_adam(architecture, theta, loss, AdamOptions(1e-300, 1e-300, 0.9, 0.999), epochs, 0,
                               output_scale=np.array([3.0, 0.25]))  # fmt: skip
    np.testing.assert_allclose(result.theta, theta, rtol=1e-15, atol=1e-290)  # zero biases moved by the 1e-300 steps
