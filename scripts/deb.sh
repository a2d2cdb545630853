#!/usr/bin/env bash
# The robot PC's Debian package (`make deb`, README "On the robot PC"), packed with dpkg's
# own tools: no cargo-deb to compile on a fresh machine (57 s of the first build).
#
#   scripts/deb.sh BINARY OUT.deb
#
# What goes where (the one list of the package's contents):
#   BINARY (stripped)             /usr/bin/omnipilot                          0755
#   debian/behavior.toml          /etc/omnipilot/behavior.toml (conffile)      0644
#   debian/omnipilot.service      /usr/lib/systemd/system/omnipilot.service    0644
#   debian/70-omnipilot.rules     /usr/lib/udev/rules.d/70-omnipilot.rules     0644
#   models/*, worlds/*            /usr/share/omnipilot/{models,worlds}/        0644
#   calib/README.md, calib/sim_omni_640x480/*  /usr/share/omnipilot/calib/     0644
#   README.md, a copyright file   /usr/share/doc/omnipilot/                    0644
# Maintainer scripts: debian/postinst, prerm, postrm (the service is registered with
# deb-systemd-helper but not enabled). The control fields come from debian/control.in with
# the version from Cargo.toml, the architecture from dpkg and Depends from dpkg-shlibdeps
# (dpkg-dev) on the binary plus the template's own. File times are SOURCE_DATE_EPOCH
# (default: the last commit's time), so the same tree packs the same bytes.
set -euo pipefail
if [ $# -ne 2 ]; then
    echo "usage: $0 BINARY OUT.deb" >&2
    exit 2
fi
bin=$1
out=$2
repo=$(cd "$(dirname "$0")/.." && pwd)
[ -x "$bin" ] || { echo "$0: $bin is not an executable (build it first: cargo build --release)" >&2; exit 1; }
for tool in dpkg-deb dpkg-shlibdeps strip; do
    command -v $tool >/dev/null || { echo "$0: $tool not found (apt-get install dpkg-dev binutils; \`make deps\` does)" >&2; exit 1; }
done

version=$(sed -n 's/^version *= *"\(.*\)"/\1/p' "$repo/Cargo.toml" | head -1)
[ -n "$version" ] || { echo "$0: no version in $repo/Cargo.toml" >&2; exit 1; }
arch=$(dpkg --print-architecture)
export SOURCE_DATE_EPOCH=${SOURCE_DATE_EPOCH:-$(git -C "$repo" log -1 --format=%ct 2>/dev/null || echo 0)}

stage=$(mktemp -d "${TMPDIR:-/tmp}/omnipilot-deb.XXXXXX")
trap 'rm -rf "$stage"' EXIT
root=$stage/root
put() { # put MODE SOURCE DEST-IN-ROOT
    install -D -m "$1" "$2" "$root/$3"
}
put 0755 "$bin" usr/bin/omnipilot
strip --strip-unneeded "$root/usr/bin/omnipilot"
put 0644 "$repo/debian/behavior.toml" etc/omnipilot/behavior.toml
put 0644 "$repo/debian/omnipilot.service" usr/lib/systemd/system/omnipilot.service
put 0644 "$repo/debian/70-omnipilot.rules" usr/lib/udev/rules.d/70-omnipilot.rules
for dir in models worlds calib/sim_omni_640x480; do
    for f in "$repo/$dir"/*; do
        [ -f "$f" ] && put 0644 "$f" "usr/share/omnipilot/$dir/$(basename "$f")"
    done
done
put 0644 "$repo/calib/README.md" usr/share/omnipilot/calib/README.md
put 0644 "$repo/README.md" usr/share/doc/omnipilot/README.md
license=$(sed -n 's/^license *= *"\(.*\)"/\1/p' "$repo/Cargo.toml" | head -1)
mkdir -p "$root/usr/share/doc/omnipilot"
cat > "$root/usr/share/doc/omnipilot/copyright" <<EOF
Format: https://www.debian.org/doc/packaging-manuals/copyright-format/1.0/
Upstream-Name: omnipilot
Copyright: omnipilot developers
License: $license
EOF
chmod 0644 "$root/usr/share/doc/omnipilot/copyright"

# Depends: the shared libraries the binary links, by dpkg-shlibdeps (it wants a
# debian/control beside it), then the template's own.
mkdir -p "$stage/shlibs/debian"
printf 'Source: omnipilot\n\nPackage: omnipilot\nArchitecture: any\n' > "$stage/shlibs/debian/control"
# Its warning that the binary is not yet installed is expected; an error is shown.
if ! shlibs=$(cd "$stage/shlibs" && dpkg-shlibdeps -O "$root/usr/bin/omnipilot" 2>"$stage/shlibdeps.err"); then
    cat "$stage/shlibdeps.err" >&2
    exit 1
fi
shlibs=${shlibs#shlibs:Depends=}
[ -n "$shlibs" ] || { echo "$0: dpkg-shlibdeps found no libraries for $bin" >&2; exit 1; }

control=$root/DEBIAN
mkdir -p "$control"
installed_kib=$(du -sk --exclude=DEBIAN "$root" | cut -f1)
sed -e "s/@VERSION@/$version/" -e "s/@ARCH@/$arch/" -e "s/@INSTALLED_SIZE@/$installed_kib/" \
    -e "s/@SHLIBS@/$shlibs/" "$repo/debian/control.in" > "$control/control"
echo /etc/omnipilot/behavior.toml > "$control/conffiles"
for script in postinst prerm postrm; do
    install -m 0755 "$repo/debian/$script" "$control/$script"
done
(cd "$root" && find . -path ./DEBIAN -prune -o -type f -print | sed 's|^\./||' | LC_ALL=C sort \
    | xargs md5sum) > "$control/md5sums"
chmod 0644 "$control/control" "$control/conffiles" "$control/md5sums"
find "$root" -exec touch -h -d "@$SOURCE_DATE_EPOCH" {} +

mkdir -p "$(dirname "$out")"
dpkg-deb --root-owner-group -Zxz -z2 --build "$root" "$out" >/dev/null
echo "$out"
