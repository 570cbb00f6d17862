#!/usr/bin/env bash
# Builds the multigrasp server image without a container registry:
#   1. a minimal Debian (debootstrap --variant=minbase) of this machine's own suite, from the
#      Debian mirror apt already uses, cached under $MULTIGRASP_BASE_DIR and imported into
#      podman as localhost/debian-min:<suite> (both made only when missing);
#   2. deploy/container/Containerfile FROM that base, with the given binary (debug info
#      stripped), models/ and deploy/config/multigrasp.toml.
#
# Usage: deploy/container/build.sh [BINARY]     (default: the release build of `multigrasp`)
# Needs root and the Debian packages podman, runc and debootstrap.
#
# Environment:
#   MULTIGRASP_IMAGE          tag to build (default localhost/multigrasp:<binary's version>)
#   MULTIGRASP_BASE_DIR       cache of the base root filesystems (/var/tmp/multigrasp-debian-base)
#   MULTIGRASP_DEBIAN_SUITE   Debian suite of the base (default: VERSION_CODENAME of /etc/os-release)
#   MULTIGRASP_DEBIAN_MIRROR  mirror for debootstrap (default: the one apt uses for that suite)
#   MULTIGRASP_REBUILD_BASE=1 make the base again even when it is cached
#   MULTIGRASP_OCI_RUNTIME    OCI runtime for podman (default runc: crun fails on hybrid cgroups)
set -euo pipefail

repo=$(cd "$(dirname "$0")/../.." && pwd)
bin=${1:-${CARGO_TARGET_DIR:-$repo/target}/release/multigrasp}
base_dir=${MULTIGRASP_BASE_DIR:-/var/tmp/multigrasp-debian-base}
runtime=${MULTIGRASP_OCI_RUNTIME:-runc}

die() {
  echo "build.sh: $*" >&2
  exit 1
}
now() { date +%s.%N; }
since() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.1f s", b - a }'; }

[ -f "$bin" ] && [ -x "$bin" ] || die "no executable binary at $bin (cargo build --release, or pass its path)"
[ "$(id -u)" = 0 ] || die "needs root (rootful podman, debootstrap)"
for tool in podman "$runtime" debootstrap; do
  command -v "$tool" >/dev/null || die "$tool is missing (apt-get install podman runc debootstrap)"
done

# The suite of this machine, so the base's glibc is the one the binary was linked against.
suite=${MULTIGRASP_DEBIAN_SUITE:-}
if [ -z "$suite" ]; then
  # shellcheck disable=SC1091
  suite=$(. /etc/os-release && [ "${ID:-}" = debian ] && echo "${VERSION_CODENAME:-}") || true
  [ -n "$suite" ] || die "not a Debian machine: set MULTIGRASP_DEBIAN_SUITE (and MULTIGRASP_DEBIAN_MIRROR)"
fi
base_image=localhost/debian-min:$suite
rootfs=$base_dir/$suite

# The first mirror apt lists for "$suite" (one-line sources.list or deb822 .sources).
apt_mirror() {
  local f
  for f in /etc/apt/sources.list /etc/apt/sources.list.d/*.list; do
    [ -r "$f" ] || continue
    awk -v s="$1" '$1 == "deb" {
        i = 2
        if ($i ~ /^\[/) { while (i <= NF && $i !~ /\]$/) i++; i++ }
        if ($(i + 1) == s) { print $i; exit }
      }' "$f"
  done
  for f in /etc/apt/sources.list.d/*.sources; do
    [ -r "$f" ] || continue
    awk -v s="$1" 'BEGIN { RS = ""; FS = "\n" }
      {
        uris = ""; suites = ""; types = ""; enabled = "yes"
        for (j = 1; j <= NF; j++) {
          l = $j
          if (l ~ /^URIs:/) { sub(/^URIs:[ \t]*/, "", l); uris = l }
          else if (l ~ /^Suites:/) { sub(/^Suites:[ \t]*/, "", l); suites = " " l " " }
          else if (l ~ /^Types:/) { sub(/^Types:[ \t]*/, "", l); types = " " l " " }
          else if (l ~ /^Enabled:/) { sub(/^Enabled:[ \t]*/, "", l); enabled = tolower(l) }
        }
        if (enabled != "no" && types ~ / deb / && index(suites, " " s " ")) {
          split(uris, u, " "); print u[1]; exit
        }
      }' "$f"
  done
}

# podman's default rlimits for a rootful container (nofile 1048576, nproc unlimited) can
# exceed what a sandboxed host allows: ask for the host's own hard limits, nproc at most
# kernel.pid_max (a sandbox may refuse more).
podman_limits=()
nofile=$(ulimit -Hn)
nproc=$(ulimit -Hu)
pid_max=$(cat /proc/sys/kernel/pid_max 2>/dev/null || echo unlimited)
if [ "$pid_max" != unlimited ] && { [ "$nproc" = unlimited ] || [ "$nproc" -gt "$pid_max" ]; }; then
  nproc=$pid_max
fi
[ "$nofile" = unlimited ] || podman_limits+=(--ulimit "nofile=$nofile:$nofile")
[ "$nproc" = unlimited ] || podman_limits+=(--ulimit "nproc=$nproc:$nproc")

mkdir -p "$base_dir"
exec 9>"$base_dir/.lock"
flock 9 # one base build at a time; concurrent builds wait and reuse it

if [ "${MULTIGRASP_REBUILD_BASE:-0}" = 1 ]; then
  rm -rf "$rootfs"
  podman image rm -f "$base_image" >/dev/null 2>&1 || true
fi
if podman image exists "$base_image"; then
  echo "base: $base_image (cached)"
else
  if [ ! -d "$rootfs" ]; then
    mirror=${MULTIGRASP_DEBIAN_MIRROR:-$(apt_mirror "$suite" | head -n1)}
    [ -n "$mirror" ] || die "no apt mirror for $suite in /etc/apt/sources.list(.d): set MULTIGRASP_DEBIAN_MIRROR"
    t=$(now)
    tmp=$rootfs.tmp.$$
    rm -rf "$tmp"
    debootstrap --variant=minbase "$suite" "$tmp" "$mirror" >"$tmp.log" 2>&1 || {
      tail -n 20 "$tmp.log" >&2
      rm -rf "$tmp"
      die "debootstrap $suite from $mirror failed (log: $tmp.log)"
    }
    rm -f "$tmp.log"
    # What an image does not need: package lists and caches, documentation, translations.
    rm -rf "$tmp"/var/cache/apt/archives/*.deb "$tmp"/var/lib/apt/lists/* \
      "$tmp"/usr/share/doc/* "$tmp"/usr/share/man/* "$tmp"/usr/share/info/* "$tmp"/usr/share/locale/*
    mv "$tmp" "$rootfs"
    echo "base: debootstrap $suite from $mirror in $(since "$t") ($(du -sh "$rootfs" | cut -f1))"
  fi
  t=$(now)
  tar -C "$rootfs" -c . | podman import --quiet \
    --change "ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin" \
    --change 'CMD ["/bin/bash"]' - "$base_image" >/dev/null
  echo "base: imported $base_image in $(since "$t")"
fi
flock -u 9

version=$("$bin" --version 2>/dev/null | awk '{ print $2 }') || true
image=${MULTIGRASP_IMAGE:-localhost/multigrasp:${version:-local}}

ctx=$(mktemp -d "${TMPDIR:-/var/tmp}/multigrasp-image.XXXXXX")
trap 'rm -rf "$ctx"' EXIT
mkdir -p "$ctx/bin" "$ctx/models"
# Debug info (hundreds of MB in a debug build) stays out of the image; the symbols stay for
# stack traces, as in the release profile.
if command -v strip >/dev/null; then
  strip --strip-debug -o "$ctx/bin/multigrasp" "$bin"
else
  cp "$bin" "$ctx/bin/multigrasp"
fi
if [ -d "$repo/models" ]; then cp -r "$repo/models/." "$ctx/models/"; fi
cp "$repo/deploy/config/multigrasp.toml" "$ctx/multigrasp.toml"

t=$(now)
# --format docker keeps the HEALTHCHECK (the OCI image format has none); --pull=never: the
# base is local and no registry is reachable.
podman build --quiet --format docker --pull=never --runtime "$runtime" "${podman_limits[@]}" \
  --build-arg "BASE=$base_image" -f "$repo/deploy/container/Containerfile" -t "$image" "$ctx" >/dev/null
echo "image: $image built in $(since "$t")"
# The binary starts on the base (its glibc and libgcc_s are there).
podman --runtime "$runtime" run --rm --network none --no-healthcheck "${podman_limits[@]}" "$image" --version >/dev/null ||
  die "the binary does not start in $image (built for another glibc? set MULTIGRASP_DEBIAN_SUITE)"
echo "run:   podman --runtime $runtime run --rm ${podman_limits[*]} -p 127.0.0.1:50051:50051 $image"
