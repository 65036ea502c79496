#!/usr/bin/env bash
# A fresh machine's setup, shared by test.sh and reproduce.sh: pdflatex (Debian's texlive) and the virtual
# environment .venv with the package installed editable with the extras given (e.g. `test,pipeline`).
# Does nothing, quietly, when .venv already holds those extras for this pyproject.toml and Python (a stamp in
# .venv records what was installed); pip's output goes to .venv/install.log and is shown only if it fails.
set -euo pipefail
cd "$(dirname "$0")/.."
extras="${1:?give the extras, e.g. test,pipeline}"
bash scripts/install_latex.sh
stamp=".venv/.obsbench-installed"
wanted="$(sha256sum pyproject.toml | cut -c1-16) $(python3 -c 'import sys; print(sys.version.split()[0])')"
if [ -x .venv/bin/python ] && [ -f "$stamp" ] && [ "$(head -n1 "$stamp")" = "$wanted" ]; then
    missing=""
    for extra in ${extras//,/ }; do
        grep -qx "$extra" <(tail -n +2 "$stamp") || missing="$missing $extra"
    done
    if [ -z "$missing" ]; then
        exit 0
    fi
    extras="$(tail -n +2 "$stamp" | paste -sd, -),$extras"  # keep what is installed, add the rest
fi
python3 -m venv .venv
if ! {
    .venv/bin/python -m pip install --quiet --upgrade pip &&
        .venv/bin/python -m pip install --quiet -e ".[${extras}]"
} >.venv/install.log 2>&1; then
    tail -n 40 .venv/install.log >&2
    echo "setup_env.sh: the install failed; the whole log is .venv/install.log" >&2
    exit 1
fi
{
    echo "$wanted"
    tr ',' '\n' <<<"$extras" | sort -u | grep -v '^$'
} >"$stamp"
