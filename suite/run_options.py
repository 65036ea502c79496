"""How and where a run goes: the parallel backends, the default results store, and ``RunOptions``.

Kept apart from the runner and the store so that the command line can offer these choices without
importing joblib, pandas or pyarrow.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from suite.core.errors import ConfigError, require_integer

# the commands' own store: outside results/, which holds the pipeline's stores (its stages depend on them), so that a
# user's `obsbench run` never makes the pipeline stale
DEFAULT_STORE = Path("runs") / "results"
PIPELINE_STORES = Path("results")
DEFAULT_TUNING_STORE = Path("runs") / "tuning"  # obsbench tune's studies (Optuna storage), outside the pipeline's
MAX_REPEATS = 1_000_000  # repeats of one experiment (the store holds one row per repeat)
BACKENDS = ("loky", "dask")
DEFAULT_CHUNK = 16
PROGRESS_STEPS = 4  # with --progress: chunks per worker at least, so that the bar moves (smaller batches)


@dataclass(frozen=True)
class RunOptions:
    # parallel tasks; None: 1 with loky, the cluster's worker threads with dask
    n_jobs: int | None = None
    backend: str = "loky"
    scheduler: str | None = None  # a Dask scheduler address, e.g. tcp://127.0.0.1:8786
    # repeats per task; default at most min(16, the solver's batch size), in a multiple of n_jobs balanced chunks
    chunk_size: int | None = None
    progress: bool | None = None  # None: a bar only on a terminal

    def __post_init__(self) -> None:
        if self.n_jobs is not None:
            require_integer("n_jobs", self.n_jobs)
        if self.backend not in BACKENDS:
            raise ConfigError(f"backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        if self.backend != "dask" and self.scheduler:
            raise ConfigError(
                f"--scheduler {self.scheduler} is only used by the dask backend, and the backend is {self.backend}: "
                "add --backend dask, or drop --scheduler"
            )
        if self.backend == "dask" and not self.scheduler:
            raise ConfigError("the dask backend needs --scheduler ADDRESS (e.g. tcp://127.0.0.1:8786)")
        if self.chunk_size is not None:
            require_integer("chunk_size", self.chunk_size)
