#!/usr/bin/env bash
# Usage: scripts/viewer_screenshot.sh RRD_FILE PNG_FILE
#
# Opens a Rerun recording in the real native Rerun viewer (with the blueprint
# it carries) on a virtual X display (Xvfb) and saves a screenshot as PNG.
# Needs no GPU or display: wgpu renders through Vulkan on Mesa's llvmpipe.
#
# The screenshot comes from the viewer's own `--screenshot-to`, which reads the
# rendered frame back from wgpu and then quits: an X screenshot of Xvfb
# (xwd/import) comes out black, and the GL backend fails under Xvfb.
#
# Leaves nothing running: the trap kills the viewer (its gRPC server runs in
# the same process) and Xvfb however the script ends. The viewer's log goes to
# stderr only on failure. Set RERUN to use another rerun binary.
set -euo pipefail

die() { echo "viewer_screenshot: $1" >&2; exit "${2:-1}"; }

[[ $# -eq 2 ]] || die "usage: $0 RRD_FILE PNG_FILE" 2
rrd=$1 png=$2
[[ -f $rrd ]] || die "no such recording: $rrd" 2
rerun=${RERUN:-"$(cd "$(dirname "$0")/.." && pwd)/.venv/bin/rerun"}
[[ -x $rerun ]] || die "rerun binary not found: $rerun" 2

# Debian packages: a virtual X server and a software Vulkan driver.
pkgs=(xvfb mesa-vulkan-drivers libvulkan1)
missing=()
for p in "${pkgs[@]}"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
if ((${#missing[@]})); then
    echo "installing ${missing[*]} ..." >&2
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${missing[@]}" >/dev/null
fi

tmp=$(mktemp -d)   # also the private XDG_RUNTIME_DIR (mode 700)
xvfb_pid='' viewer_pid=''
cleanup() {
    set +e   # best effort from here on
    if [[ -n $viewer_pid ]]; then   # timeout passes the signal on to its process group
        kill "$viewer_pid" 2>/dev/null; wait "$viewer_pid" 2>/dev/null
        for _ in $(seq 50); do kill -0 -- "-$viewer_pid" 2>/dev/null || break; sleep 0.1; done
    fi
    if [[ -n $xvfb_pid ]]; then kill "$xvfb_pid" 2>/dev/null; wait "$xvfb_pid" 2>/dev/null; fi
    rm -rf "$tmp"
}
trap cleanup EXIT
trap 'exit 130' INT; trap 'exit 143' TERM

# Xvfb picks a free display number itself (-displayfd) and writes it once it
# accepts connections, so waiting for that number also waits for readiness.
# The viewer goes on screen 1; the pointer sits on the tiny screen 0, so no
# hover tooltip lands in the picture.
Xvfb -displayfd 3 -screen 0 64x64x24 -screen 1 1600x1000x24 -nolisten tcp \
    3>"$tmp/display" 2>"$tmp/xvfb.log" &
xvfb_pid=$!
for _ in $(seq 100); do
    [[ -s $tmp/display ]] && break
    kill -0 "$xvfb_pid" 2>/dev/null || die "Xvfb failed: $(tail -n 3 "$tmp/xvfb.log")"
    sleep 0.1
done
[[ -s $tmp/display ]] || die "Xvfb did not start within 10 s"
# RUST_LOG=error keeps the viewer's warning toasts ("running inside Docker",
# "software rasterizer") out of the picture; what it still logs are errors.
display=$(<"$tmp/display")
export DISPLAY=":$display.1" XDG_RUNTIME_DIR=$tmp RUST_LOG=error NO_COLOR=1
unset WAYLAND_DISPLAY

"$rerun" analytics disable >/dev/null 2>&1 || true
rm -f "$png"
# --new/--bind: the viewer's local server takes a free port on localhost only,
# instead of 0.0.0.0:9876 (or handing the file to a viewer already there).
# timeout runs it in a process group of its own and signals the whole group, so
# the real binary under the .venv/bin/rerun Python wrapper goes too.
timeout 60 "$rerun" "$rrd" --renderer vulkan --new --bind 127.0.0.1 \
    --window-size 1280x800 --screenshot-to "$png" >"$tmp/viewer.log" 2>&1 &
viewer_pid=$!
rc=0; wait "$viewer_pid" || rc=$?
viewer_pid=''
if ((rc != 0)) || [[ ! -s $png ]]; then
    tail -n 20 "$tmp/viewer.log" >&2
    ((rc == 124)) && die "viewer timed out after 60 s"
    [[ -s $png ]] || die "viewer exited with status $rc and wrote no screenshot to $png"
    die "viewer exited with status $rc"
fi
if grep -q ERROR "$tmp/viewer.log"; then
    cat "$tmp/viewer.log" >&2
    die "viewer reported an error (see above); the screenshot $png shows it"
fi
echo "wrote $png"
