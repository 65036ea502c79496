"""Where the time of `dvc repro` goes: ``python -m benchmarks pipeline_timing [--profile quick] [--in-place]``.

Runs the whole pipeline from scratch in a temporary copy of the working tree (results, tables and
figures removed; no compiled-kernel cache) and reads each stage's own timing lines: training and MLflow
logging per experiment, then observer, tables, figures and the LaTeX report. ``--in-place`` runs
`dvc repro` in this working tree instead, on params.yaml's pipeline_profiles (so that its outputs are kept:
remove results/<profile>/, mlflow.db and the __pycache__ folders first for a from-scratch time). Writes
reports/benchmarks/pipeline_<profile>.json and .md (the harness's record): the latest run in full, and under
"runs" the headline numbers of every run of the same profile on the same machine and code revision (a run
appends to them), so that a verdict can cite all of them and not the luckiest.

Two reference workloads are timed just before and just after the run, in the same conditions (CPU seconds, the mean
of the two): REFERENCE, a fixed LM training on one core, and BLAS_REFERENCE, a fixed amount of numpy matmul (the
LM floor's product) at its best one-thread rate. The run's time over each is a ratio that a slow phase of a shared
machine changes less than the seconds themselves. The first trains with the suite's own LM, so a faster LM lowers
it too; the second does not depend on the suite's code, so its ratio also compares runs of different code.

A phase of a shared VM can start or end in the middle of a run, which workloads timed before and after it do not
see. So a probe also samples the machine through the run: a process that every PROBE_INTERVAL_S seconds times
PROBE_PRODUCTS one-thread numpy matmuls of the LM floor's shape (CPU seconds, about 0.1 s a sample: under 1% of
a core), beside the pipeline's processes. The median sample is the run's probe time; the same workload timed
PROBE_IDLE_SAMPLES times on the idle machine just before the run gives the idle one. "dvc_repro_over_probe" is
the run's seconds in units of its probe time.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.harness import RECORDS, Record, command_line
from suite.pipeline import ROOT, copy_working_tree, pipeline_profiles
from suite.provenance import machine_description

# the reference workload: bp1's greedy PINN, the fast profile's settings, 8 seeds, 100 LM iterations a stage, one core
REFERENCE = {"fixed_linear": "true", "train_grid": "lobatto", "max_iterations": "100", "gram_product": "syrk",
             "image_radius": "0.5", "train_points": "12"}  # fmt: skip
# the BLAS reference: this many GFLOP of numpy's matmul (64, 64, 456) x (64, 456, 64), at its best-of-30 rate
# (lm_throughput.numpy_matmul_rate, which runs on one thread)
BLAS_REFERENCE_GFLOP = 100
PROBE_INTERVAL_S = 15.0
PROBE_PRODUCTS = 1000
PROBE_IDLE_SAMPLES = 5
# the probe's process: PROBE_PRODUCTS products (64, 456) x (456, 64) per sample, every interval (0 or less: at once,
# for the given number of samples), each sample's CPU seconds printed as it is taken
PROBE = """
import sys, time
import numpy as np
interval, products, samples = float(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
a = np.random.default_rng(0).standard_normal((64, 456))
b, out = a.T.copy(), np.empty((64, 64))
np.matmul(a, b, out=out)
taken = 0
while samples <= 0 or taken < samples:
    if interval > 0:
        time.sleep(interval)
    started = time.process_time()
    for _ in range(products):
        np.matmul(a, b, out=out)
    print(time.process_time() - started, flush=True)
    taken += 1
"""
STAGE = re.compile(r"^Running stage '([^']+)'")
TRAINING = re.compile(r"\((\d+) computed\), (\d+) failed, ([0-9.]+) s$")
MLFLOW = re.compile(r"MLflow: (\d+) repeat runs? logged in ([0-9.]+) s")
TOOK = re.compile(r"^stage \S+ took ([0-9.]+) s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--profile", default="quick")
    parser.add_argument("--in-place", action="store_true", help="run dvc repro here, keeping its outputs")
    parser.add_argument(
        "--keep-results", type=Path, help="copy the copy's results/<profile> to this folder before it is deleted"
    )
    args = parser.parse_args()
    before, blas_before = reference_seconds(), blas_reference_seconds()
    idle = _probe(0.0, PROBE_IDLE_SAMPLES).communicate()[0]
    environment = {k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_")}
    environment["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{environment['PATH']}"
    probe = _probe(PROBE_INTERVAL_S, 0)
    try:
        if args.in_place:
            args.profile = "+".join(pipeline_profiles())
            started = time.perf_counter()
            result = subprocess.run([sys.executable, "-m", "dvc", "repro"], cwd=ROOT, env=environment,
                                    capture_output=True, text=True)  # fmt: skip
            total = time.perf_counter() - started
        else:
            result, total = _in_a_copy(args.profile, environment, args.keep_results)
    finally:
        probe.terminate()
    samples = {"idle": _samples(idle), "run": _samples(probe.communicate()[0])}
    _report(
        args.profile,
        result,
        total,
        (before + reference_seconds()) / 2,
        (blas_before + blas_reference_seconds()) / 2,
        samples,
    )


def _probe(interval: float, samples: int) -> subprocess.Popen:
    """The probe's process (PROBE), on one BLAS thread, its samples on its standard output."""
    threads = {name: "1" for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    return subprocess.Popen(
        [sys.executable, "-c", PROBE, str(interval), str(PROBE_PRODUCTS), str(samples)],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, **threads},
    )


def _samples(printed: str) -> list[float]:
    return [round(float(line), 4) for line in printed.split()]


def reference_seconds() -> float:
    """CPU seconds of the reference workload (REFERENCE), in a fresh process (its kernel compiled once before)."""
    script = (
        "import json, sys, time\nfrom problems import get_problem\nfrom solvers import build_solver\n"
        "solver = build_solver('pinn-greedy', json.loads(sys.argv[1]))\nproblem = get_problem('bp1')\n"
        "solver.solve(problem, [0])\nstarted = time.process_time()\nsolver.solve(problem, list(range(8)))\n"
        "print(time.process_time() - started)\n"
    )
    return _seconds_in_a_fresh_process(script, json.dumps(REFERENCE))


def blas_reference_seconds() -> float:
    """CPU seconds of BLAS_REFERENCE_GFLOP of numpy's matmul at its best one-thread rate, in a fresh process."""
    script = (
        "import sys\nsys.path.insert(0, 'benchmarks')\nfrom lm_throughput import numpy_matmul_rate\n"
        "print(float(sys.argv[1]) / numpy_matmul_rate(64))\n"
    )
    return _seconds_in_a_fresh_process(script, str(BLAS_REFERENCE_GFLOP))


def _seconds_in_a_fresh_process(script: str, argument: str) -> float:
    """The number ``script`` (run with ``argument`` in the project's root) prints last."""
    done = subprocess.run([sys.executable, "-c", script, argument], capture_output=True, text=True, check=True,
                          cwd=ROOT)  # fmt: skip
    return float(done.stdout.strip().splitlines()[-1])


def _in_a_copy(profile: str, environment: dict, keep: Path | None = None):
    with tempfile.TemporaryDirectory() as folder:
        repository = Path(folder)
        copy_working_tree(repository, (profile,))
        subprocess.run(["git", "init", "-q"], cwd=repository, check=True)
        started = time.perf_counter()
        result = subprocess.run([sys.executable, "-m", "dvc", "repro"], cwd=repository, env=environment,
                                capture_output=True, text=True)  # fmt: skip
        total = time.perf_counter() - started
        if keep is not None and result.returncode == 0:
            shutil.copytree(repository / "results" / profile, keep, dirs_exist_ok=True)
    return result, total


def _report(
    profile: str, result, total: float, reference: float, blas_reference: float, probe: dict[str, list[float]]
) -> None:
    if result.returncode != 0:
        sys.exit(result.stdout[-3000:] + result.stderr[-3000:])
    stages, current = {}, None
    for line in result.stdout.splitlines():
        if match := STAGE.match(line):
            current = match.group(1)
            stages[current] = {}
        elif current and (match := TRAINING.search(line)):  # an experiment stage runs each of a profile's
            label = line[: match.start()].rsplit(":", 1)[0].strip()
            experiment = {"repeats": int(match.group(1)), "training_s": float(match.group(3))}
            stages[current].setdefault("experiments", {})[label] = experiment
        elif current and (match := MLFLOW.search(line)) and stages[current].get("experiments"):
            experiment["mlflow_s"] = float(match.group(2))
        elif current and (match := TOOK.match(line)):
            stages[current]["stage_s"] = float(match.group(1))
    summary = {
        "profile": profile,
        "machine": machine_description(),
        "dvc_repro_s": round(total, 1),
        "reference_cpu_s": round(reference, 2),
        "dvc_repro_over_reference": round(total / reference, 1),
        "blas_reference_cpu_s": round(blas_reference, 2),
        "dvc_repro_over_blas_reference": round(total / blas_reference, 1),
        "probe_idle_cpu_s": round(statistics.median(probe["idle"]), 4),
        "probe_run_cpu_s": round(statistics.median(probe["run"]), 4),
        "dvc_repro_over_probe": round(total / statistics.median(probe["run"]), 0),
        "probe": {
            "interval_s": PROBE_INTERVAL_S,
            "products": PROBE_PRODUCTS,
            "shape": "(64, 456) x (456, 64)",
            "idle_samples_cpu_s": probe["idle"],
            "run_samples_cpu_s": probe["run"],
        },
        "training_s": round(
            sum(e["training_s"] for s in stages.values() for e in s.get("experiments", {}).values()), 1
        ),
        "mlflow_s": round(
            sum(e.get("mlflow_s", 0) for s in stages.values() for e in s.get("experiments", {}).values()), 1
        ),
        "stages": stages,
    }
    summary["code_revision"] = code_revision()
    name = f"pipeline_{profile}"
    previous = RECORDS / f"{name}.json"
    summary = with_earlier_runs(summary, json.loads(previous.read_text()) if previous.exists() else None)
    Record(
        name,
        f"The {profile} profile's dvc repro from scratch",
        command_line("pipeline_timing"),
        "Wall seconds of one `dvc repro`; the reference workloads (CPU seconds) timed just before and after it, "
        "the probe sampled through it.",
        summary,
    ).write(summary_lines(summary))


def summary_lines(summary: dict) -> list[str]:
    """The record's markdown: the headline ratios, each stage's seconds, and every run of the same code."""
    lines = [
        f"`dvc repro` {summary['dvc_repro_s']:.0f} s: {summary['dvc_repro_over_reference']:.0f}x the LM reference "
        f"({summary['reference_cpu_s']:.2f} CPU s), {summary['dvc_repro_over_blas_reference']:.0f}x the BLAS "
        f"reference ({summary['blas_reference_cpu_s']:.2f} CPU s), {summary['dvc_repro_over_probe']:.0f}x the "
        f"probe's median sample; training {summary['training_s']:.0f} s, MLflow {summary['mlflow_s']:.0f} s.",
        "",
        "| stage | seconds |",
        "|---|---|",
        *(f"| {stage} | {timing.get('stage_s', float('nan')):.1f} |" for stage, timing in summary["stages"].items()),
        "",
        "| run | dvc repro s | over the LM reference | over the BLAS reference |",
        "|---|---|---|---|",
        *(
            f"| {i} | {run['dvc_repro_s']} | {run['dvc_repro_over_reference']} | "
            f"{run['dvc_repro_over_blas_reference']} |"
            for i, run in enumerate(summary["runs"], 1)
        ),
    ]
    return lines


RUN_FIELDS = ("dvc_repro_s", "reference_cpu_s", "dvc_repro_over_reference", "blas_reference_cpu_s",
              "dvc_repro_over_blas_reference", "probe_idle_cpu_s", "probe_run_cpu_s", "dvc_repro_over_probe",
              "training_s")  # fmt: skip


def code_revision(tree: Path = ROOT) -> str:
    """A working tree's commit, with "+changes" where tracked files outside reports/ (what the pipeline and
    the benchmarks write, this record included) differ from it."""
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=tree, capture_output=True, text=True)
    changed = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", ".", ":!reports"], cwd=tree).returncode != 0
    return head.stdout.strip() + ("+changes" if changed else "")


def with_earlier_runs(summary: dict, previous: dict | None) -> dict:
    """summary with "runs": the previous record's runs (or the previous record as one) where it measured the
    same profile on the same machine and code revision, then this run's headline numbers."""
    runs = []
    same = ("profile", "machine", "code_revision")
    if previous is not None and all(previous.get(key) == summary[key] for key in same):
        runs = previous.get("runs") or [{field: previous.get(field) for field in RUN_FIELDS}]
    return {**summary, "runs": [*runs, {field: summary[field] for field in RUN_FIELDS}]}


if __name__ == "__main__":
    main()
