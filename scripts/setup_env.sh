#!/usr/bin/env bash
# Create or reuse the dev environment .venv (Python 3.11, bpy 5.0.1 and friends). Idempotent.
#
#   1. Checks the X11/GL client libraries that bpy loads; installs them with apt-get when root. Also
#      chromium for the report-page test: installed when root, else one line saying the test will skip.
#   2. Finds python3.11 (or $PYTHON) and creates .venv when it is missing or broken.
#   3. Installs requirements/runtime.txt + headless.txt (ray) + dev.txt with -c constraints.txt, then anny
#      from requirements/data.txt with --no-deps --require-hashes (only its CC0 data files are read).
#   4. Writes .venv/.doasido-stamp (sha256 of the inputs); a later run with the same inputs skips pip.
#
# Quiet unless it does something. Usage: bash scripts/setup_env.sh   (or: make venv)
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

VENV=.venv
STAMP="$VENV/.doasido-stamp"
INPUTS=(constraints.txt requirements/runtime.txt requirements/headless.txt requirements/dev.txt requirements/data.txt
    scripts/setup_env.sh)

die() {
    echo "setup_env: error: $*" >&2
    exit 1
}
say() { echo "setup_env: $*"; }

is_root() { [ "$(id -u)" -eq 0 ]; }

apt_install() {
    # apt_install PKG... : install Debian packages quietly (root only).
    say "apt-get install $*"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq >/dev/null
    apt-get install -y -qq --no-install-recommends "$@" >/dev/null
}

# --- 1. System libraries bpy needs (Debian 12 package -> soname) --------------------------------
PKGS=(libx11-6 libxrender1 libxfixes3 libxi6 libxkbcommon0 libsm6 libice6 libxext6 libxcb1 libgl1)
SONAMES=(libX11.so.6 libXrender.so.1 libXfixes.so.3 libXi.so.6 libxkbcommon.so.0 libSM.so.6 libICE.so.6
    libXext.so.6 libxcb.so.1 libGL.so.1)

missing_libs() {
    local ldconfig cache i
    ldconfig="$(command -v ldconfig || true)"
    [ -n "$ldconfig" ] || ldconfig=/sbin/ldconfig
    [ -x "$ldconfig" ] || return 0 # no ldconfig: cannot tell, let bpy's import speak
    cache="$("$ldconfig" -p)"
    for i in "${!PKGS[@]}"; do
        # ldconfig -p lines: "<TAB>libX11.so.6 (libc6,x86-64) => /lib/x86_64-linux-gnu/libX11.so.6"
        if ! grep -qE "^[[:space:]]+${SONAMES[$i]//./\\.} \(" <<<"$cache"; then
            printf '%s ' "${PKGS[$i]}"
        fi
    done
}

read -r -a MISSING <<<"$(missing_libs)"
if [ "${#MISSING[@]}" -gt 0 ]; then
    if is_root && command -v apt-get >/dev/null; then
        apt_install "${MISSING[@]}"
        read -r -a MISSING <<<"$(missing_libs)"
        [ "${#MISSING[@]}" -eq 0 ] || die "still missing after apt-get: ${MISSING[*]}"
    else
        die "missing system libraries for bpy; run: sudo apt-get update && sudo apt-get install -y --no-install-recommends ${MISSING[*]}"
    fi
fi

# Headless Chromium for the report-page test (#16). Optional: without it that test skips, so never fatal.
# Looked for as tests/helpers/chromium.py does: $DOASIDO_CHROMIUM when set, else these names on PATH.
CHROMIUM_HINT="the report-page test will be skipped; install it with: sudo apt-get install -y chromium"
have_chromium() {
    local cand
    for cand in chromium chromium-browser google-chrome google-chrome-stable; do
        command -v "$cand" >/dev/null && return 0
    done
    return 1
}
if [ -n "${DOASIDO_CHROMIUM:-}" ]; then
    command -v "$DOASIDO_CHROMIUM" >/dev/null || say "DOASIDO_CHROMIUM=$DOASIDO_CHROMIUM is not an executable: $CHROMIUM_HINT"
elif ! have_chromium; then
    if is_root && command -v apt-get >/dev/null; then
        if ! apt_install chromium || ! have_chromium; then
            say "chromium could not be installed: $CHROMIUM_HINT"
        fi
    else
        say "chromium not found: $CHROMIUM_HINT"
    fi
fi

# --- 2. Python 3.11 and the venv -----------------------------------------------------------------
is_py311() { "$1" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' >/dev/null 2>&1; }

find_python() {
    local cand
    for cand in "${PYTHON:-}" python3.11 python3; do
        [ -n "$cand" ] || continue
        if command -v "$cand" >/dev/null && is_py311 "$cand"; then
            command -v "$cand"
            return 0
        fi
    done
    return 1
}

create_venv() {
    local py
    py="$(find_python)" || die "Python 3.11 not found (Blender 5.0 uses 3.11); install it, e.g. 'apt-get install -y python3.11 python3.11-venv' on Debian 12, or set PYTHON=/path/to/python3.11"
    if ! "$py" -c 'import ensurepip, venv' >/dev/null 2>&1; then
        # Debian splits venv/ensurepip into python3.11-venv.
        if is_root && command -v apt-get >/dev/null; then
            apt_install python3.11-venv
        else
            die "$py cannot create venvs (no ensurepip); run: sudo apt-get install -y python3.11-venv"
        fi
    fi
    rm -rf "$VENV"
    say "creating $VENV with $py"
    "$py" -m venv "$VENV" || die "'$py -m venv $VENV' failed"
}

if [ ! -x "$VENV/bin/python" ] || ! is_py311 "$VENV/bin/python"; then
    [ ! -e "$VENV" ] || say "$VENV is not a working Python 3.11 venv; recreating it"
    create_venv
fi

# --- 3. Packages, skipped when the stamp matches -------------------------------------------------
for f in "${INPUTS[@]}"; do
    [ -f "$f" ] || die "missing $f"
done
WANT="$(sha256sum "${INPUTS[@]}" | sha256sum | cut -d' ' -f1)"
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$WANT" ]; then
    exit 0
fi

PIP=("$VENV/bin/python" -m pip --disable-pip-version-check -q)
say "installing packages into $VENV (constraints.txt)"
"${PIP[@]}" install --progress-bar off -c constraints.txt -r requirements/runtime.txt -r requirements/headless.txt \
    -r requirements/dev.txt
"${PIP[@]}" install --progress-bar off --no-deps --require-hashes -r requirements/data.txt
"$VENV/bin/python" -c 'import bpy, numpy, cv2, onnxruntime, scipy, trimesh' >/dev/null 2>&1 ||
    die "$VENV installed but 'import bpy, numpy, cv2, onnxruntime, scipy, trimesh' fails; run: $VENV/bin/python -c 'import bpy'"
echo "$WANT" >"$STAMP"
say "$VENV ready"
