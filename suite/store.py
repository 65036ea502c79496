"""The results store: one parquet file per experiment, every finished repeat, written atomically.

``<root>/<problem>/<slug>.parquet`` holds one row per repeat: the flat record (see ``RECORD_KEYS``) plus
the trained parameters, if any, as a list column. Writes go to a temporary file in the same folder and
are renamed over the old one (atomic on POSIX), under a file lock, merging by repeat index: a killed
writer leaves the old file whole, and two writers never duplicate or lose a repeat. Every data page
carries a CRC-32 (parquet's page checksum), verified on every read: damage inside the file is refused
instead of read back as other numbers (files written before checksums get them on their next write).
"""

from __future__ import annotations

import contextlib
import gc
import io
import json
import os
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from filelock import FileLock

from problems import problem_registry
from solvers import solver_registry
from solvers.base import LEGACY_STATUSES, USABLE_STATUSES
from suite.core.errors import ObsbenchError, StoreError, UnknownNameError
from suite.core.lazy import lazy_module
from suite.core.metrics import metric_names
from suite.experiment import Experiment
from suite.run_options import DEFAULT_STORE

pd = lazy_module("pandas")  # a store's summary (obsbench runs) is read with pyarrow alone

RECORD_KEYS = (
    "problem",
    "solver",
    "label",
    "config",
    "fingerprint",
    "code_version",
    "root_seed",
    "repeat",
    "seed",
    "status",
    "message",
    "loss",
    "iterations",
    "wall_time_s",
)
PARAMETERS = "parameters"
# each stage's loss curve, as JSON [[stage, iterations, loss], ...] (stage from 1; the loss to 6 significant
# digits, for drawing; null where it is not finite);
# stores written before it have no such column, which is not a difference (see computed_differences)
LOSS_CURVE = "loss_curve"
# the numeric platform that computed the row (suite.provenance.numeric_platform); stores written before it have
# none ("unknown"). Not a computed value: a row's numbers are reproducible bit for bit on its own platform only
PLATFORM = "platform"
UNKNOWN_PLATFORM = "unknown"
# when and how long a repeat's batch trained, in this worker's process, by which checkout (suite.runner.BatchClock);
# stores written before them have none. wall_time_s and cpu_time_s are the batch's shared by optimizer iterations
TIMING_KEYS = ("cpu_time_s", "trained_at", "batch_wall_s", "batch_size", "revision")
MEASURED_KEYS = ("wall_time_s", *TIMING_KEYS)  # the only stored values that are measured, not computed
OPTIONAL_KEYS = (LOSS_CURVE,)
# across platforms the same seed starts from the same network, and the LM's first iterations agree to round-off
# before it grows along the trajectory: the loss curve's points up to this many iterations of the first stage
# must agree to CURVE_RTOL (the curve keeps 6 significant digits, so two roundings differ by up to 1e-5 relative)
CROSS_PLATFORM_ITERATIONS = 2
CURVE_RTOL = 2e-5
PARQUET_MAGIC = b"PAR1"


def record_keys(n: int) -> tuple[str, ...]:
    return (*RECORD_KEYS, *metric_names(n))


@dataclass(frozen=True)
class ResultStore:
    root: Path = DEFAULT_STORE

    def path(self, experiment: Experiment) -> Path:
        return Path(self.root) / experiment.problem / f"{experiment.slug}.parquet"

    def _lock(self, path: Path) -> FileLock:
        path.parent.mkdir(parents=True, exist_ok=True)
        return FileLock(str(path) + ".lock")

    @staticmethod
    def read_file(path: Path) -> pd.DataFrame:
        """A store file with the chunks appended to it and not yet compacted (``merge``; the first writer of a
        repeat wins), or StoreError naming the file and the way out."""
        frame = ResultStore._read_one(Path(path))
        chunks = _chunk_files(Path(path))
        if not chunks:
            return frame
        whole = pd.concat([frame, *(ResultStore._read_one(chunk, Path(path)) for chunk in chunks)], ignore_index=True)
        return whole.drop_duplicates("repeat", keep="first").reset_index(drop=True)

    @staticmethod
    def _read_one(path: Path, named: Path | None = None) -> pd.DataFrame:
        """One parquet file, checked as the store file ``named`` (itself, or the file a chunk belongs to)."""
        data, unreadable = _file_bytes(Path(path))
        failure = None
        try:
            # decoded in this thread (use_threads=False, pre_buffer=False): a failed read then leaves no task of
            # pyarrow's thread pools running into interpreter shutdown, where it aborts the process (the CLI's
            # exit 2 on a damaged store came out once as SIGABRT, "terminate called without an active exception")
            frame = pd.read_parquet(
                io.BytesIO(data), page_checksum_verification=True, use_threads=False, pre_buffer=False
            )
        except Exception as error:  # pyarrow raises several types for damaged files
            failure = f"{type(error).__name__}: {error}"
        if failure is not None:
            # raised outside the handler, so nothing keeps pyarrow's failed reader alive, and collected now:
            # a reader that lives into interpreter shutdown aborts the process (apache/arrow#34314)
            gc.collect()
            raise unreadable(failure)
        _check_schema(_Header.of_frame(frame), Path(named or path), unreadable)
        frame["status"] = frame["status"].replace(LEGACY_STATUSES)  # e.g. not_converged, now budget
        return frame

    @staticmethod
    def read_summary(path: Path) -> StoreSummary:
        """What ``obsbench runs`` lists of a store file, read with pyarrow alone (no pandas) and checked as
        :meth:`read_file` checks the whole file; StoreError likewise."""
        import pyarrow.parquet as pq

        if _chunk_files(Path(path)):  # a run in progress, or interrupted: its chunks count too
            frame = ResultStore.read_file(path)
            usable = frame[frame["status"].isin(USABLE_STATUSES)]
            median = float(usable["T1_Linf"].median()) if len(usable) else float("nan")
            return StoreSummary(str(frame["label"].iloc[0]), len(frame), len(frame) - len(usable), median)
        data, unreadable = _file_bytes(Path(path))
        failure = None
        try:
            # ParquetFile.read, not pq.read_table: the dataset reader behind read_table imports pandas; every
            # column is read, so that every page's checksum is verified as read_file verifies it
            parquet = pq.ParquetFile(io.BytesIO(data), page_checksum_verification=True, pre_buffer=False)
            table = parquet.read(use_threads=False)
            names = table.schema.names
            wanted = [key for key in (*_IDENTITY_KEYS, "status", "T1_Linf") if key in names]
            columns = {name: table.column(name).to_pylist() for name in wanted}
            repeat_type = str(table.schema.field("repeat").type) if "repeat" in names else ""
        except Exception as error:  # pyarrow raises several types for damaged files
            failure = f"{type(error).__name__}: {error}"
        if failure is not None:
            gc.collect()  # as in read_file
            raise unreadable(failure)
        rows = table.num_rows
        header = _Header(tuple(names), rows, repeat_type, repeat_type.startswith(("int", "uint")), columns)
        _check_schema(header, Path(path), unreadable)
        statuses = [LEGACY_STATUSES.get(status, status) for status in columns["status"]]
        usable = [i for i, status in enumerate(statuses) if status in USABLE_STATUSES]
        errors = np.array([columns["T1_Linf"][i] for i in usable], dtype=np.float64)  # None (null) -> NaN
        errors = errors[~np.isnan(errors)]  # as pandas' median: NaN (no closed-form T) skipped
        median = float(np.median(errors)) if errors.size else float("nan")
        return StoreSummary(str(columns["label"][0]), rows, rows - len(usable), median)

    def load(self, experiment: Experiment) -> pd.DataFrame:
        """The experiment's stored repeats (all of them, also beyond experiment.repeats), sorted by repeat."""
        path = self.path(experiment)
        if not path.exists():
            return pd.DataFrame(columns=[*record_keys(0), PARAMETERS])
        frame = self.read_file(path)
        self._check_fingerprint(frame, experiment, path)
        return frame.sort_values("repeat").reset_index(drop=True)

    @staticmethod
    def _check_fingerprint(frame: pd.DataFrame, experiment: Experiment, path: Path) -> None:
        stored = set(frame["fingerprint"].astype(str))
        if stored and stored != {experiment.fingerprint}:
            raise StoreError(
                f"results file {path} holds {experiment.label} under other settings (fingerprint "
                f"{', '.join(sorted(stored))}, now {experiment.fingerprint}; a default or the numerical code "
                "changed?). Move it aside, or pass another --store, to keep both"
            )

    def probe(self, experiment: Experiment) -> None:
        """Refuse, before any training, a store the results could not be written to: a --store that is a file,
        a folder without write permission, or a file system that refuses the file's name."""
        path = self.path(experiment)
        existing = next(folder for folder in (path.parent, *path.parent.parents) if folder.exists())
        if not existing.is_dir():
            raise StoreError(f"--store {self.root}: {existing} is a file, not a folder; give a folder for the results")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            probe = path.with_name(f".{path.name}.{os.getpid()}.probe")  # as long a name as the results' own
            probe.write_bytes(PARQUET_MAGIC)
            os.replace(probe, probe.with_suffix(".renamed"))
            probe.with_suffix(".renamed").unlink()
        except OSError as error:
            raise StoreError(
                f"cannot write results into {path.parent} ({error.strerror or error}); choose a writable --store"
            ) from None

    def missing(self, experiment: Experiment) -> list[int]:
        done = set(self.load(experiment)["repeat"].astype(int))
        return [i for i in range(experiment.repeats) if i not in done]

    def merge(self, experiment: Experiment, rows: pd.DataFrame) -> None:
        """Add ``rows`` at a cost of O(their number), whatever the experiment's size: the first chunk is the
        experiment's file, each later one a file of its own beside it (``<file>.chunks/``, named by when it was
        written, so that the first writer of a repeat wins), which every reader reads with it and ``compact``
        folds in. If the write fails (disk full, a file-size limit), the rows are saved to a rescue file first and
        the error says where."""
        path = self.path(experiment)
        rows = rows.drop_duplicates("repeat", keep="first").sort_values("repeat").reset_index(drop=True)
        try:
            with self._lock(path):
                if not path.exists():
                    _replace_atomically(path, rows)
                else:
                    folder = _chunk_folder(path)
                    folder.mkdir(exist_ok=True)
                    _replace_atomically(folder / f"{time.time_ns():020d}-{os.getpid()}.parquet", rows)
        except OSError as error:
            rescue = _rescue(experiment, rows)
            raise StoreError(
                f"writing {path} failed ({error.strerror or error}); its {len(rows)} newly computed repeat(s) were "
                f"saved to {rescue}: free space or raise the limit, then copy that file over {path} if {path} is "
                "missing, or rerun (the stored repeats are kept)"
            ) from None

    def compact(self, experiment: Experiment) -> None:
        """Fold the experiment's appended chunks into its file (one rewrite, at the end of a run), sorted by
        repeat; the chunks are removed once the file holds them."""
        path = self.path(experiment)
        with self._lock(path):
            if not _chunk_files(path):
                return
            frame = self.read_file(path).sort_values("repeat").reset_index(drop=True)
            _replace_atomically(path, frame)
            _remove_chunks(path)

    def restamp(self, path: Path, experiment: Experiment) -> pd.DataFrame:
        """Stamp every row of ``path`` as ``experiment``'s (fingerprint, code version, label); see suite.restamp."""
        with self._lock(path):
            frame = self.read_file(path).sort_values("repeat").reset_index(drop=True)
            frame = frame.assign(
                fingerprint=experiment.fingerprint, code_version=experiment.code_version, label=experiment.label
            )
            _replace_atomically(path, frame)
            _remove_chunks(path)
        return frame

    def files(self) -> Iterator[Path]:
        root = Path(self.root)
        if root.exists():  # also the pipeline's per-experiment stores below results/; not a file's chunks
            yield from sorted(path for path in root.rglob("*.parquet") if not path.parent.name.endswith(CHUNKS))


def _file_bytes(path: Path):
    """A store file's bytes, checked to be a whole parquet file, and the error that names it and the way out."""

    def unreadable(reason: str) -> StoreError:
        return StoreError(
            f"results file {path} is unreadable ({reason}). It was left untouched. "
            f"To recompute its repeats, move it aside (mv '{path}' '{path}.bad') and run again; "
            f"if it is tracked by DVC, `dvc checkout` restores the last committed version"
        )

    # one open() of one inode: pyarrow opens a path more than once, and a writer's rename between
    # those opens would pair the old file's footer with the new file's pages
    try:
        data = path.read_bytes()
    except OSError as error:  # a directory named *.parquet, a file without read permission
        raise unreadable(f"{type(error).__name__}: {error.strerror or error}") from None
    if len(data) < 12 or data[:4] != PARQUET_MAGIC or data[-4:] != PARQUET_MAGIC:
        # a cheap check with a plain reason, before pyarrow parses a footer that is not there
        raise unreadable("not a whole parquet file: it does not begin and end with PAR1")
    return data, unreadable


@dataclass(frozen=True)
class StoreSummary:
    """One store file as ``obsbench runs`` lists it."""

    label: str
    repeats: int
    failed: int
    median_T1_Linf: float  # over the usable repeats; NaN without a closed-form T or without usable repeats


# the columns whose values the schema check reads: they name the experiment a file holds
_IDENTITY_KEYS = ("problem", "solver", "label", "config", "code_version", "root_seed")


@dataclass(frozen=True)
class _Header:
    """What the schema check reads of a store file: its column names, row count, whether repeats are integers,
    and the values of the columns that name its experiment (from a pandas frame or a pyarrow table alike)."""

    columns: tuple[str, ...]
    rows: int
    repeat_type: str  # the repeat column's type, as its reader names it ("" without such a column)
    integer_repeats: bool
    values: dict[str, list]

    @classmethod
    def of_frame(cls, frame: pd.DataFrame) -> _Header:
        keys = [key for key in _IDENTITY_KEYS if key in frame.columns]
        present = "repeat" in frame.columns
        integer = present and pd.api.types.is_integer_dtype(frame["repeat"])
        kind = str(frame["repeat"].dtype) if present else ""
        return cls(tuple(frame.columns), len(frame), kind, integer, {key: frame[key].tolist() for key in keys})


def _check_schema(header: _Header, path: Path, unreadable) -> None:
    """What every reader relies on, checked once here: the record columns, at least one row, integer repeats,
    one experiment whose settings parse, the metric columns of its problem, and that the file is the one its
    name says (a copied or renamed file would be read as another experiment's)."""
    missing = [key for key in RECORD_KEYS if key not in header.columns]
    if missing:
        raise unreadable(f"it lacks the columns {', '.join(missing)}")
    if header.rows == 0:
        raise unreadable("it holds no repeats")
    if not header.integer_repeats:
        raise unreadable(f"its repeat column holds {header.repeat_type}, not integers")
    for key in ("problem", "solver", "config", "root_seed"):
        if len({repr(value) for value in header.values[key]}) != 1:
            raise unreadable(f"its rows belong to more than one experiment (several values of {key})")
    first = {key: values[0] for key, values in header.values.items()}
    try:
        settings = json.loads(first["config"])
        if not isinstance(settings, dict):
            raise ValueError("not a JSON object")
    except ValueError as error:
        raise unreadable(f"its config is not the JSON of the settings ({error})") from None
    problem = str(first["problem"])
    try:
        n = problem_registry()[problem].n
    except UnknownNameError:
        raise _unregistered(path, "problem", problem) from None
    absent = [name for name in metric_names(n) if name not in header.columns]
    if absent:
        raise unreadable(f"it lacks the metric columns {', '.join(absent)}")
    solver = str(first["solver"])
    if solver not in solver_registry():
        raise _unregistered(path, "solver", solver)
    try:
        expected = Path(problem) / f"{_experiment_of_row(first, header.rows).slug}.parquet"
    except ObsbenchError as error:  # an unknown option, a value out of range
        raise unreadable(str(error)) from None
    if path.parent.name != expected.parent.name or path.name != expected.name:
        here = f"{path.parent.name}/{path.name}"
        raise unreadable(f"it holds {first['label']}, whose file is {expected}, not {here}")


def _unregistered(path: Path, kind: str, name: str) -> StoreError:
    """A store of a problem or solver this process does not know: a plug-in not loaded, most likely."""
    return StoreError(
        f"results file {path} holds the {kind} {name!r}, which is not registered here: if it comes from a plug-in, "
        "load it (--plugin PATH, or the OBSBENCH_PLUGINS environment variable); the file was left untouched"
    )


def _rescue(experiment: Experiment, rows: pd.DataFrame) -> Path:
    """The rows in a parquet file in the system's temporary folder (where a full results disk is least likely)."""
    handle, name = tempfile.mkstemp(prefix=f"obsbench-rescue-{experiment.problem}-", suffix=".parquet")
    os.close(handle)
    rows.to_parquet(name, index=False, write_page_checksum=True)
    return Path(name)


CHUNKS = ".chunks"  # <slug>.parquet.chunks/: the chunks appended to <slug>.parquet since it was last compacted


def _chunk_folder(path: Path) -> Path:
    return path.with_name(path.name + CHUNKS)


def _chunk_files(path: Path) -> list[Path]:
    """The chunks appended to a store file, in the order they were written."""
    folder = _chunk_folder(path)
    return sorted(folder.glob("*.parquet")) if folder.is_dir() else []


def _remove_chunks(path: Path) -> None:
    for chunk in _chunk_files(path):
        chunk.unlink()
    with contextlib.suppress(OSError):
        _chunk_folder(path).rmdir()


def _replace_atomically(path: Path, frame: pd.DataFrame) -> None:
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    os.close(handle)
    try:
        os.chmod(temporary, 0o644)  # mkstemp makes it private; a results file is for everyone to read
        frame.to_parquet(temporary, index=False, write_page_checksum=True)
        os.replace(temporary, path)
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)


def parameter_matrix(frame: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """(repeat indices, parameters (R, P)) of the rows that hold trained parameters."""
    if PARAMETERS not in frame.columns:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 0))
    rows = frame[frame[PARAMETERS].map(lambda v: v is not None and len(v) > 0)]
    if rows.empty:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 0))
    return rows["repeat"].to_numpy(np.int64), np.stack([np.asarray(v, dtype=np.float64) for v in rows[PARAMETERS]])


def experiment_of(frame: pd.DataFrame) -> Experiment:
    """The experiment a store file's rows belong to (repeats = how many rows it holds)."""
    return _experiment_of_row(frame.iloc[0], len(frame))


def _experiment_of_row(first, rows: int) -> Experiment:
    settings = tuple(sorted(json.loads(first["config"]).items()))
    return Experiment(
        str(first["problem"]),
        str(first["solver"]),
        rows,
        int(first["root_seed"]),
        settings,
        str(first["code_version"] or ""),
    )


def export_networks(experiment: Experiment, frame: pd.DataFrame, path: Path) -> Path | None:
    """The stored networks of ``frame`` as a ``save_networks`` file (``obsbench observe --load`` reads it)."""
    from solvers.network import save_networks

    repeats, parameters = parameter_matrix(frame)
    problem, solver = experiment.build()
    architecture = solver.network_architecture(problem)
    if not len(repeats) or architecture is None:
        return None
    seeds = frame.set_index("repeat").loc[repeats, "seed"].to_numpy(np.int64)
    save_networks(
        path,
        architecture,
        parameters,
        seeds,
        problem=experiment.problem,
        label=experiment.label,
        repeats=repeats.tolist(),
        fingerprint=experiment.fingerprint,
    )
    return path


def encode_loss_curve(stages: list[dict]) -> str | None:
    """The LOSS_CURVE cell of a solution's per-stage stats (each stage's "curve": (iterations, loss) pairs);
    None for a solver without stages."""
    triples = [
        [index, int(iterations), float(f"{loss:.6g}") if np.isfinite(loss) else None]
        for index, stage in enumerate(stages, start=1)
        for iterations, loss in stage.get("curve", ())
    ]
    return json.dumps(triples, allow_nan=False) if triples else None


def decode_loss_curve(cell) -> list[tuple[int, int, float]]:
    """(stage, iterations, loss) triples of a LOSS_CURVE cell (none for an empty cell or an older store)."""
    if not isinstance(cell, str):
        return []
    return [(int(stage), int(iterations), np.nan if loss is None else float(loss)) for stage, iterations, loss in
            json.loads(cell)]  # fmt: skip


def _column_differs(column: str, fresh: pd.DataFrame, stored: pd.DataFrame) -> bool:
    """An optional column is compared only on the rows where both have it (a store resumed across the change
    that added it has it on its later rows only)."""
    if column not in OPTIONAL_KEYS:
        return column not in fresh or column not in stored or not fresh[column].equals(stored[column])
    if column not in fresh or column not in stored:
        return False
    both = fresh[column].notna() & stored[column].notna()
    return fresh.loc[both, column].tolist() != stored.loc[both, column].tolist()


def computed_differences(fresh: pd.DataFrame, stored: pd.DataFrame) -> list[str]:
    """Where two stores' records disagree in anything but the measured keys: the same repeats, each column
    equal value for value (and dtype), every parameter bit; an optional column (OPTIONAL_KEYS) only on the rows
    where both have it. Empty when one is a bitwise recomputation of the other."""
    fresh = fresh.sort_values("repeat").reset_index(drop=True)
    stored = stored.sort_values("repeat").reset_index(drop=True)
    if fresh["repeat"].tolist() != stored["repeat"].tolist():
        return [f"repeats {fresh['repeat'].tolist()[:5]}... against {stored['repeat'].tolist()[:5]}..."]
    found = [
        f"column {column}"
        for column in sorted(set(fresh.columns) | set(stored.columns))
        if column not in (*MEASURED_KEYS, PLATFORM, PARAMETERS) and _column_differs(column, fresh, stored)
    ]
    for repeat, new, old in zip(fresh["repeat"], fresh[PARAMETERS], stored[PARAMETERS]):
        if (new is None) != (old is None) or (new is not None and not np.array_equal(np.asarray(new), np.asarray(old))):
            found.append(f"parameters of repeat {int(repeat)}")
    return found


def components(frame: pd.DataFrame) -> int:
    """The number of components n of T a store frame scores (its T<i>_Linf columns)."""
    return sum(1 for c in frame.columns if c.startswith("T") and c.endswith("_Linf"))


def platforms(frame: pd.DataFrame) -> list[str]:
    """Each row's numeric platform (UNKNOWN_PLATFORM where the store predates the column)."""
    if PLATFORM not in frame:
        return [UNKNOWN_PLATFORM] * len(frame)
    return [value if isinstance(value, str) else UNKNOWN_PLATFORM for value in frame[PLATFORM]]


def cross_platform_differences(fresh: pd.DataFrame, stored: pd.DataFrame) -> list[str]:
    """What must hold between a recomputation and a store made on another numeric platform, where the end
    results differ by round-off grown along each LM trajectory: the same repeats, seeds, statuses and iteration
    budgets' experiment (fingerprint), and each repeat's loss curve equal to CURVE_RTOL through the first
    CROSS_PLATFORM_ITERATIONS iterations (the same initial network and first steps). A repeat without a loss curve
    (the power series, an older store) is compared on its error norms instead, to 1e-6 relative wherever they
    exceed 1e-9 (a closed-form computation: only round-off-level norms differ more). Empty when all hold."""
    fresh = fresh.sort_values("repeat").reset_index(drop=True)
    stored = stored.sort_values("repeat").reset_index(drop=True)
    if fresh["repeat"].tolist() != stored["repeat"].tolist():
        return [f"repeats {fresh['repeat'].tolist()[:5]}... against {stored['repeat'].tolist()[:5]}..."]
    found = [f"column {key}" for key in ("fingerprint", "seed", "status") if not fresh[key].equals(stored[key])]
    norms = list(metric_names(components(stored)))

    def first_iterations(frame: pd.DataFrame, index: int) -> list[tuple[int, float]]:
        curve = decode_loss_curve(frame[LOSS_CURVE].iloc[index]) if LOSS_CURVE in frame else []
        return [(i, loss) for stage, i, loss in curve if stage == 1 and i <= CROSS_PLATFORM_ITERATIONS]

    for index, repeat in enumerate(fresh["repeat"]):
        new, old = first_iterations(fresh, index), first_iterations(stored, index)
        if new and old:
            if [i for i, _ in new] != [i for i, _ in old] or not np.allclose(
                [loss for _, loss in new], [loss for _, loss in old], rtol=CURVE_RTOL, atol=0
            ):
                found.append(f"first iterations' losses of repeat {int(repeat)}: {new} against {old}")
            continue
        a, b = fresh.loc[index, norms].to_numpy(float), stored.loc[index, norms].to_numpy(float)
        large = (np.abs(a) > 1e-9) | (np.abs(b) > 1e-9)
        if not np.allclose(a[large], b[large], rtol=1e-6, atol=0, equal_nan=True):
            found.append(f"error norms of repeat {int(repeat)}")
    return found


def reproduction_differences(fresh: pd.DataFrame, stored: pd.DataFrame) -> tuple[list[str], str]:
    """How a recomputation (``fresh``, made on this machine) disagrees with a store, and how they were compared:
    bit for bit (``computed_differences``) where the stored rows come from this numeric platform or match
    anyway; where they do not and were made on another platform or on one not recorded, by
    ``cross_platform_differences``. Returns (differences, a phrase saying how)."""
    fresh = fresh.sort_values("repeat").reset_index(drop=True)
    stored = stored.sort_values("repeat").reset_index(drop=True)
    bitwise = computed_differences(fresh, stored)
    if not bitwise:
        return [], "bit for bit"
    if fresh["repeat"].tolist() != stored["repeat"].tolist():
        return bitwise, "bit for bit"
    made_on, here = np.array(platforms(stored)), np.array(platforms(fresh))
    same = (made_on == here) & (made_on != UNKNOWN_PLATFORM)  # an unrecorded platform is not known to be this one
    if same.all():
        return bitwise, "bit for bit"
    found = computed_differences(fresh[same], stored[same]) if same.any() else []
    found += cross_platform_differences(fresh[~same], stored[~same])
    others = ", ".join(sorted(set(made_on[~same])))
    return found, f"across platforms (stored on {others}; here {here[0]})"
