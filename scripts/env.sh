# Source me: makes libtorch (PyPI torch==2.13.0, the version tch 0.26 is built for) available to cargo and to
# the binaries. Installs it into a cache directory outside the repository on first use and reuses it after.
#
#   DRLISA_CACHE   where the cache lives (default: ${XDG_CACHE_HOME:-$HOME/.cache}/drlisa)
#   LIBTORCH       set it to use your own libtorch 2.13 instead (the manual route; nothing is installed)
DRLISA_CACHE="${DRLISA_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/drlisa}"
export DRLISA_CACHE
if [ -n "${LIBTORCH:-}" ]; then
    export LD_LIBRARY_PATH="$LIBTORCH/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
else
    _drlisa_torch="$DRLISA_CACHE/torch-2.13.0"
    if ! "$_drlisa_torch/bin/python" -c 'import torch, sys; sys.exit(torch.__version__.split("+")[0] != "2.13.0")' 2>/dev/null; then
        echo "drlisa: installing libtorch (PyPI torch==2.13.0, ~4.7 GB) into $_drlisa_torch" >&2
        mkdir -p "$DRLISA_CACHE"
        python3 -m venv "$_drlisa_torch" || return 1
        "$_drlisa_torch/bin/pip" install --quiet --disable-pip-version-check torch==2.13.0 || return 1
    fi
    # tch's build script runs `python` (from PATH) when VIRTUAL_ENV is set and asks it for the include and library paths.
    export VIRTUAL_ENV="$_drlisa_torch" PATH="$_drlisa_torch/bin:$PATH"
    export LIBTORCH_USE_PYTORCH=1
    _drlisa_torch_lib="$("$_drlisa_torch/bin/python" -W ignore -c 'import os, torch; print(os.path.join(os.path.dirname(torch.__file__), "lib"))' 2>/dev/null)"
    export LD_LIBRARY_PATH="$_drlisa_torch_lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
    unset _drlisa_torch _drlisa_torch_lib
fi
