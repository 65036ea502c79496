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
PACKAGES=(texlive-latex-base texlive-latex-recommended lmodern)
# another install (unattended-upgrades, a second setup) holds apt's locks: wait for it rather than fail at once
apt_get() {
    local try
    for try in 1 2 3 4 5 6 7 8 9 10; do
        if DEBIAN_FRONTEND=noninteractive $SUDO apt-get -o DPkg::Lock::Timeout=120 "$@"; then
            return 0
        fi
        echo "install_latex.sh: apt-get $1 failed (another install holding apt's lock?); retry $try of 10 in 20 s" >&2
        sleep 20
    done
    echo "install_latex.sh: apt-get $1 kept failing; install the packages by hand and rerun:" \
        "sudo apt-get install ${PACKAGES[*]}" >&2
    return 1
}
apt_get update -qq
apt_get install -y -qq --no-install-recommends "${PACKAGES[@]}" >/dev/null
