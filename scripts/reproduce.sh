#!/usr/bin/env bash
# Set up a fresh machine and run the pipeline (MLflow in ./mlflow.db).
#   bash scripts/reproduce.sh           # `dvc repro` here: every profile of params.yaml's pipeline_profiles
#                                       # from the committed stores (on a fresh clone nothing is stale: seconds)
#   bash scripts/reproduce.sh fast      # retrain one profile from scratch (the README's main job; its time:
#                                       # README, Performance) in a copy of this tree under runs/<profile>/,
#                                       # then compare its stores with the committed ones (bit for bit on their
#                                       # own CPU; on another, the same seeds, statuses and
#                                       # first LM iterations); quick and any other
#                                       # defined profile work too. No tracked file here changes.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh pipeline
export PATH="$PWD/.venv/bin:$PATH"
profile="${1:-}"
if [ -z "$profile" ]; then
    time dvc repro
    dvc status
    dvc metrics show
    exit 0
fi
work="runs/$profile"
rm -rf "$work"
mkdir -p "$work"
python -c "import sys; from pathlib import Path; from suite.pipeline import copy_working_tree; copy_working_tree(Path(sys.argv[1]), (sys.argv[2],))" "$work" "$profile"
(
    cd "$work"
    git init -q && git add -A
    time dvc repro
    dvc metrics show
)
bash scripts/pipeline-stage compare --profile "$profile" --fresh "$work/results/$profile"
echo "the $profile profile's retrained results, reports/ and mlflow.db are in $work; no tracked file of this tree changed"
