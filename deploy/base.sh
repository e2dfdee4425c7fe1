#!/usr/bin/env bash
# Build (once) a local Debian bookworm base image where no registry can be reached:
# debootstrap --variant=minbase from the machine's apt mirror, then `podman import` (or
# `docker import`). Cached twice: the image stays in the engine's storage, and the root
# filesystem's tarball under $FCOOPER_DEPLOY_CACHE, so a second run (another engine, or a reset
# storage) costs seconds, not a minute.
#
#   deploy/base.sh [podman|docker] [IMAGE]   prints the image name (default podman,
#                                            localhost/fcooper-base:bookworm)
set -euo pipefail

engine=podman
case "${1:-}" in podman | docker) engine=$1 && shift ;; esac
image="${1:-localhost/fcooper-base:bookworm}"
cache="${FCOOPER_DEPLOY_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/fcooper-deploy}"
tarball="$cache/base-bookworm.tar"
# python3 + venv for the edge image, ca-certificates for pip and apt over https.
packages="python3,python3-venv,ca-certificates"

# The first deb822 or one-line "URIs" of the machine's apt sources that serves Debian itself.
apt_mirror() {
    local uri
    uri=$(grep -hE '^(URIs:|deb )' /etc/apt/sources.list /etc/apt/sources.list.d/*.list \
        /etc/apt/sources.list.d/*.sources 2>/dev/null |
        grep -oE 'https?://[^ ]*/debian/?( |$)' | grep -v security | head -n1 | tr -d ' ')
    echo "${uri:-http://deb.debian.org/debian}"
}

if "$engine" image inspect "$image" >/dev/null 2>&1; then
    echo "$image"
    exit 0
fi

if [ ! -s "$tarball" ]; then
    command -v debootstrap >/dev/null || { echo "base.sh: debootstrap is not installed" >&2; exit 1; }
    mkdir -p "$cache"
    root=$(mktemp -d "$cache/rootfs.XXXXXX")
    trap 'rm -rf "$root"' EXIT
    mirror=$(apt_mirror)
    echo "base.sh: debootstrap bookworm from $mirror (about a minute)" >&2
    debootstrap --variant=minbase --include="$packages" bookworm "$root" "$mirror" >&2
    # Same mirror inside the image, so `apt-get install` works in a build (deploy/prometheus).
    echo "deb $mirror bookworm main" >"$root/etc/apt/sources.list"
    rm -rf "$root"/var/cache/apt/archives/*.deb "$root"/var/lib/apt/lists/*
    tar -C "$root" -cf "$tarball.part" .
    mv "$tarball.part" "$tarball"
fi

"$engine" import --change 'CMD ["/bin/bash"]' "$tarball" "$image" >/dev/null
echo "$image"
