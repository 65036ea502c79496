#!/usr/bin/env bash
# Set up a fresh machine and run the main job: the whole DVC pipeline on the embedded defaults
# (params.yaml's profile, MLflow in ./mlflow.db).
#   bash scripts/reproduce.sh            # the default profile, in this tree (results/, reports/, dvc.lock)
#   bash scripts/reproduce.sh quick      # another profile, in a copy of this tree under runs/quick/: its
#                                        # results, reports, dvc.lock and mlflow.db stay there, and no tracked
#                                        # file here changes
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh pipeline
export PATH="$PWD/.venv/bin:$PATH"
profile="${1:-}"
default="$(python -c "from suite.pipeline import load_profile; print(load_profile().name)")"
if [ -z "$profile" ] || [ "$profile" = "$default" ]; then
    time dvc repro
    dvc metrics show
    exit 0
fi
python -c "import sys; from suite.pipeline import load_profile; load_profile(name=sys.argv[1])" "$profile"
work="runs/$profile"
rm -rf "$work"
mkdir -p "$work"
python - "$work" "$profile" <<'PY'
import re
import sys
from pathlib import Path

from suite.pipeline import copy_working_tree

work, profile = Path(sys.argv[1]), sys.argv[2]
copy_working_tree(work)
params = work / "params.yaml"
params.write_text(re.sub(r"^profile: .*$", f"profile: {profile}", params.read_text(), count=1, flags=re.M))
PY
cd "$work"
git init -q && git add -A
time dvc repro
dvc metrics show
echo "the $profile profile's results, reports/ and mlflow.db are in $work; no tracked file of this tree changed"
