# Sourced by scripts/test.sh and scripts/run.sh: what the viewer needs on a machine without a display.
# Installs Xvfb and Mesa's Vulkan/GL software drivers from Debian when missing, and gives winit/wgpu a runtime dir.
if ! command -v xvfb-run >/dev/null 2>&1; then
    echo "installing xvfb and mesa-vulkan-drivers (Debian) for the viewer's headless window…" >&2
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq >&2 && $SUDO apt-get install -y -qq xvfb mesa-vulkan-drivers libvulkan1 xauth >&2
fi
if [ -z "${XDG_RUNTIME_DIR:-}" ] || [ ! -d "${XDG_RUNTIME_DIR}" ]; then
    export XDG_RUNTIME_DIR="${TMPDIR:-/tmp}/drlisa-xdg-$(id -u)"
    mkdir -p -m 700 "$XDG_RUNTIME_DIR"
fi
