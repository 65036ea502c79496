"""A batch of S fully connected networks R^n -> R^n held as one (S, P) parameter tensor (float64).

Layout of one network's P parameters, layer by layer: W (out x in, row-major) then the bias. The
paper's network is n -> 5 sigmoid -> 5 sigmoid -> n linear: P = 57 for n = 2.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache

import numpy as np

from suite.core.errors import ConfigError, require_integer
from suite.core.lazy import lazy_module

torch = lazy_module("torch")  # imported by the first computation: reading a solver's settings does without it

INVARIANT_BLOCK = 32
# the compiled kernel's (solvers/pinn_kernel.py) products for J^T J and its networks per pass through one reused
# buffer (3.4 MB for the paper's network; 4 to 32 cost the same): here, so that settings validate without numba
GRAM_PRODUCTS = ("bmm", "syrk", "tiled")
CHUNK = 16


def rms_scale(values: np.ndarray, n: int) -> np.ndarray:
    """Each column's root mean square over the rows of ``values`` (N, n), 1 where that is 0 or N = 0: the scale
    that standardises a variable about the origin."""
    rms = np.sqrt(np.mean(values**2, axis=0)) if len(values) else np.ones(n)
    return np.where(rms > 0, rms, 1.0)


def batch_invariant(function: Callable[[torch.Tensor], torch.Tensor]) -> Callable[[torch.Tensor], torch.Tensor]:
    """Apply a transcendental element-wise function so that each network's values do not depend on its batch.

    torch evaluates exp/sigmoid/tanh with SIMD code and the last partial vector of a tensor with scalar
    code, which rounds differently; padding each network's block to a multiple of INVARIANT_BLOCK elements
    puts every element on the same code path whatever the batch.
    """

    def invariant(a: torch.Tensor) -> torch.Tensor:
        flat = a.reshape(a.shape[0], -1)
        pad = (-flat.shape[1]) % INVARIANT_BLOCK
        if pad == 0 and a.is_contiguous():
            return function(a)
        padded = torch.nn.functional.pad(flat, (0, pad))
        return function(padded)[:, : flat.shape[1]].reshape(a.shape)

    return invariant


ACTIVATIONS = ("sigmoid", "tanh")


@cache
def activation(name: str) -> tuple[Callable[[torch.Tensor], torch.Tensor], Callable[[torch.Tensor], torch.Tensor]]:
    """(sigma, sigma') of an activation, sigma' written in terms of the pre-activation."""
    sigma = batch_invariant(getattr(torch, name))
    if name == "sigmoid":
        return sigma, lambda a: sigma(a) * (1 - sigma(a))
    return sigma, lambda a: 1 - sigma(a) ** 2


INITIALIZATIONS = ("glorot", "normal")


def small_matmul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """a (..., I, K) @ b (..., K, J) as an explicit sum over k in a fixed order.

    The contractions here are tiny (K = n or a layer width); BLAS picks kernels by the folded batch
    shape, so its rounding would depend on how many networks share a batch. Element-wise products
    and sums do not, which makes every network's numbers independent of its batch.
    """
    total = a[..., :, 0:1] * b[..., 0:1, :]
    for k in range(1, a.shape[-1]):
        total = total + a[..., :, k : k + 1] * b[..., k : k + 1, :]
    return total


@dataclass(frozen=True)
class Architecture:
    """The network; with ``linear`` (an n x n matrix, rows as tuples) its output is ``linear @ x + network(x)``:
    a fixed, untrained linear part, so that the parameters carry only the nonlinear remainder."""

    n: int
    widths: tuple[int, ...] = (5, 5)
    activation: str = "sigmoid"
    linear: tuple[tuple[float, ...], ...] | None = None

    def __post_init__(self) -> None:
        if not self.widths:
            raise ConfigError("widths must list at least one hidden layer, e.g. widths=5,5")
        for width in self.widths:
            require_integer("every width", width, hint=f" (e.g. widths=5,5; got widths={self.widths!r})")
        if self.activation not in ACTIVATIONS:
            raise ConfigError(f"activation must be one of {', '.join(ACTIVATIONS)}; got {self.activation!r}")
        if self.linear is not None:
            matrix = np.asarray(self.linear, dtype=np.float64)
            if matrix.shape != (self.n, self.n) or not np.all(np.isfinite(matrix)):
                raise ConfigError(f"linear must be a finite {self.n}x{self.n} matrix; got {self.linear!r}")
            object.__setattr__(self, "linear", tuple(tuple(float(v) for v in row) for row in matrix))

    def linear_matrix(self, dtype=None) -> torch.Tensor | None:
        return None if self.linear is None else torch.tensor(self.linear, dtype=dtype or torch.float64)

    @property
    def layer_sizes(self) -> list[tuple[int, int]]:
        sizes = [self.n, *self.widths, self.n]
        return [(sizes[i + 1], sizes[i]) for i in range(len(sizes) - 1)]  # (out, in)

    @property
    def parameter_count(self) -> int:
        return sum(out * inp + out for out, inp in self.layer_sizes)

    def unflatten(self, params: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """(..., P) -> [(W (..., out, in), c (..., out)), ...]."""
        layers, offset = [], 0
        for out, inp in self.layer_sizes:
            W = params[..., offset : offset + out * inp].reshape(*params.shape[:-1], out, inp)
            offset += out * inp
            c = params[..., offset : offset + out]
            offset += out
            layers.append((W, c))
        return layers

    def initial_parameters(self, seed: int, method: str = "glorot") -> np.ndarray:
        """One network's parameters from its own generator: Glorot-uniform weights, zero biases (MATLAB's
        default for fully connected layers), or standard-normal weights and biases."""
        if method not in INITIALIZATIONS:
            raise ConfigError(f"init must be one of {', '.join(INITIALIZATIONS)}; got {method!r}")
        rng = np.random.default_rng(seed)
        chunks = []
        for out, inp in self.layer_sizes:
            if method == "glorot":
                bound = math.sqrt(6.0 / (out + inp))
                chunks += [rng.uniform(-bound, bound, out * inp), np.zeros(out)]
            else:
                chunks += [rng.standard_normal(out * inp), rng.standard_normal(out)]
        return np.concatenate(chunks)

    def forward(self, params: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """params (S, P), x (S, M, n) or (M, n) -> (S, M, n)."""
        sigma = activation(self.activation)[0]
        layers = self.unflatten(params)
        h = x if x.dim() == 3 else x.expand(params.shape[0], *x.shape)
        inputs = h
        for index, (W, c) in enumerate(layers):
            h = small_matmul(h, W.transpose(-1, -2)) + c.unsqueeze(-2)
            if index < len(layers) - 1:
                h = sigma(h)
        if self.linear is not None:
            h = h + small_matmul(inputs, self.linear_matrix(params.dtype).T)
        return h

    def jacobian_at_zero(self, params: torch.Tensor) -> torch.Tensor:
        """dT_hat/dx(0) for every network: (S, n, n), by the chain rule through the layers."""
        sigma, derivative = activation(self.activation)
        layers = self.unflatten(params)
        batch = params.shape[0]
        h = torch.zeros(batch, self.n, dtype=params.dtype, device=params.device)
        jac = torch.eye(self.n, dtype=params.dtype, device=params.device).expand(batch, self.n, self.n)
        for index, (W, c) in enumerate(layers):
            a = small_matmul(W, h.unsqueeze(-1)).squeeze(-1) + c
            jac = small_matmul(W, jac)
            if index < len(layers) - 1:
                jac = derivative(a).unsqueeze(-1) * jac
                h = sigma(a)
        if self.linear is not None:
            jac = jac + self.linear_matrix(params.dtype).to(params.device)
        return jac


@dataclass(frozen=True, eq=False)
class NetworkMap:
    """One trained network as a map (P, n) -> (P, n): called on numpy arrays, or on tensors through ``torch``."""

    architecture: Architecture
    params: np.ndarray

    def torch(self, x: torch.Tensor) -> torch.Tensor:
        theta = torch.as_tensor(np.asarray(self.params, dtype=np.float64))[None]
        return self.architecture.forward(theta, x)[0]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self.torch(torch.as_tensor(np.asarray(x, dtype=np.float64))).numpy()


def as_numpy_map(architecture: Architecture, params: np.ndarray) -> NetworkMap:
    """One trained network as a numpy function (P, n) -> (P, n)."""
    return NetworkMap(architecture, np.array(params, dtype=np.float64))


def save_networks(path, architecture: Architecture, parameters: np.ndarray, seeds, **metadata) -> None:
    """Write trained networks (one row of ``parameters`` per seed) and their architecture to an .npz file."""
    import json

    np.savez(
        path,
        parameters=np.asarray(parameters, dtype=np.float64),
        seeds=np.asarray(list(seeds), dtype=np.int64),
        architecture=json.dumps(
            {
                "n": architecture.n,
                "widths": list(architecture.widths),
                "activation": architecture.activation,
                "linear": None if architecture.linear is None else [list(row) for row in architecture.linear],
            }
        ),
        metadata=json.dumps(metadata, default=str),
    )


def load_networks(path) -> tuple[Architecture, np.ndarray, np.ndarray, dict]:
    """The inverse of :func:`save_networks`: (architecture, parameters (S, P), seeds (S,), metadata). A file
    that is not such a record is refused with what is wrong (nothing in it is ever executed: no pickles)."""
    import json
    import zipfile

    def bad(reason: str) -> ConfigError:
        return ConfigError(f"{path} is not a saved-networks file (.npz from --save-networks): {reason}")

    keys = ("architecture", "parameters", "seeds", "metadata")
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [key for key in keys if key not in data.files]
            if not missing:
                spec, parameters, seeds, metadata = (
                    json.loads(str(data["architecture"])),
                    np.asarray(data["parameters"]),
                    np.asarray(data["seeds"]),
                    json.loads(str(data["metadata"])),
                )
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, MemoryError) as error:  # json: ValueError
        raise bad(f"{type(error).__name__}: {error}") from None
    if missing:
        raise bad(f"it lacks {', '.join(missing)}")
    if not isinstance(spec, dict) or not {"n", "widths", "activation"} <= set(spec):
        raise bad("its architecture needs n, widths and activation")
    if not isinstance(metadata, dict):
        raise bad("its metadata is not a JSON object")
    linear = spec.get("linear")
    try:
        architecture = Architecture(
            require_integer("the architecture's n", spec["n"]),
            tuple(spec["widths"]),
            spec["activation"],
            None if linear is None else tuple(map(tuple, linear)),
        )
    except (ConfigError, TypeError) as error:
        raise bad(f"its architecture is not valid: {error}") from None
    if parameters.ndim != 2 or parameters.shape[1] != architecture.parameter_count:
        raise bad(
            f"parameters have shape {parameters.shape}; the architecture needs (networks, "
            f"{architecture.parameter_count})"
        )
    if parameters.dtype.kind != "f" or not np.all(np.isfinite(parameters)):
        raise bad("its parameters are not all finite floating-point numbers")
    if seeds.ndim != 1 or len(seeds) != len(parameters) or len(seeds) == 0 or seeds.dtype.kind not in "iu":
        raise bad(f"it needs one integer seed per network, got seeds of shape {seeds.shape} for {len(parameters)}")
    return architecture, parameters.astype(np.float64), seeds, metadata
