#!/usr/bin/env bash
# The first-build figure (issue 16): `make run` then `make test` as a fresh machine runs
# them — a clean clone of HEAD with an empty target/ and an empty cargo home, so every crate
# is downloaded and compiled from nothing. System packages are whatever this
# machine has: apt-get time is not in the figure. Prints both times and the load average,
# and keeps the logs in the work folder.
#
#   scripts/first-build.sh [WORKDIR]     # default: a new folder under /tmp
set -euo pipefail
repo=$(git -C "$(dirname "$0")/.." rev-parse --show-toplevel)
work=${1:-$(mktemp -d /tmp/first-build.XXXXXX)}
mkdir -p "$work"
git clone -q "$repo" "$work/omnipilot"
# Only the toolchain itself (cargo, rustc, rustfmt from its sysroot) is on PATH: tools
# installed into the old cargo home must not be found, and the registry and the
# installed tools start empty.
toolchain_bin="$(rustc --print sysroot)/bin"
export CARGO_HOME="$work/cargo-home"
export PATH="$CARGO_HOME/bin:$toolchain_bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"
mkdir -p "$CARGO_HOME"
cd "$work/omnipilot"
echo "first build of $(git rev-parse --short HEAD) in $work (load $(cut -d' ' -f1-3 /proc/loadavg))"
t0=$(date +%s)
make run > "$work/make-run.log" 2>&1
t1=$(date +%s)
make test > "$work/make-test.log" 2>&1
t2=$(date +%s)
echo "make run:  $((t1 - t0)) s"
echo "make test: $((t2 - t1)) s"
echo "total:     $((t2 - t0)) s (load $(cut -d' ' -f1-3 /proc/loadavg)); logs in $work"
