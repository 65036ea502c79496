#!/usr/bin/env bash
# pdflatex with booktabs, graphicx and the Latin Modern fonts from Debian's packages, if they are not there yet
# (needs root or sudo).
set -euo pipefail
# lmodern: the Latin Modern fonts in T1 encoding (the report's \usepackage[T1]{fontenc}; without them T1 would
# fall back to bitmap fonts)
if command -v pdflatex >/dev/null 2>&1 && kpsewhich lmodern.sty >/dev/null 2>&1; then
    exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    SUDO="sudo"
fi
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends \
    texlive-latex-base texlive-latex-recommended lmodern >/dev/null
