# Source me: a cached virtual environment with pyboreas (the Boreas devkit), the external judge of formats and
# evaluation in the test suite. Exports DRLISA_PYBOREAS_PYTHON for the tests.
DRLISA_CACHE="${DRLISA_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/drlisa}"
_drlisa_pyb="$DRLISA_CACHE/pyboreas-venv"
if ! "$_drlisa_pyb/bin/python" -c 'import pyboreas, cv2, scipy, yaml, pylgmath' 2>/dev/null; then
    echo "drlisa: installing pyboreas into $_drlisa_pyb" >&2
    mkdir -p "$DRLISA_CACHE"
    python3 -m venv "$_drlisa_pyb" || return 1
    # pyboreas declares opencv-python, which needs a display stack; the headless build imports cleanly.
    "$_drlisa_pyb/bin/pip" install --quiet --disable-pip-version-check --no-deps \
        asrl-pyboreas==2.0.0 asrl-pylgmath asrl-pysteam || return 1
    "$_drlisa_pyb/bin/pip" install --quiet --disable-pip-version-check \
        numpy opencv-python-headless matplotlib pyyaml scipy || return 1
fi
export DRLISA_PYBOREAS_PYTHON="$_drlisa_pyb/bin/python"
unset _drlisa_pyb
