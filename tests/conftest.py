import pytest
import torch

torch.set_default_dtype(torch.float64)


@pytest.fixture(scope="session")
def problems():
    from problems import problem_registry

    return problem_registry()
