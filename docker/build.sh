#!/bin/sh
# Builds the shearcell image (docker/Dockerfile) from the repository root with docker, podman or
# buildah, the first that works here. Usage: docker/build.sh [TAG]   (default: shearcell)
#   SHEARCELL_BUILDER=docker|podman|buildah  force one
#   JOBS=N                                   compile jobs inside the build (default: its nproc)
#   BASE=debian:12                           the base image of both stages
# When the base image is neither local nor pullable (no registry, as in sandboxes), it is made
# with debootstrap (Debian: apt-get install debootstrap; root) from a Debian mirror
# (DEBIAN_MIRROR, default http://deb.debian.org/debian), upgraded from bookworm-updates and
# bookworm-security (DEBIAN_SECURITY_MIRROR) and imported under that name.
set -eu
cd "$(dirname "$0")/.."
tag=${1:-shearcell}
base=${BASE:-debian:12}
mirror=${DEBIAN_MIRROR:-http://deb.debian.org/debian}

pick() {
  if [ -n "${SHEARCELL_BUILDER:-}" ]; then echo "$SHEARCELL_BUILDER"; return; fi
  # A docker client without a daemon (docker info fails) does not count.
  if command -v docker >/dev/null 2>&1 && docker info >/dev/null 2>&1; then echo docker; return; fi
  if command -v podman >/dev/null 2>&1; then echo podman; return; fi
  if command -v buildah >/dev/null 2>&1; then echo buildah; return; fi
  echo "build.sh: none of docker (with a daemon), podman, buildah here; Debian: apt-get install buildah" >&2
  exit 1
}
builder=$(pick)
echo "build.sh: building $tag with $builder (base $base)"

have_base() {
  case $builder in
    docker) docker image inspect "$base" >/dev/null 2>&1 || timeout 60 docker pull -q "$base" >/dev/null 2>&1 ;;
    *) $builder inspect --type image "$base" >/dev/null 2>&1 \
         || timeout 60 $builder pull -q "$base" >/dev/null 2>&1 ;;
  esac
}

if ! have_base; then
  case $base in
    debian:12|debian:bookworm|docker.io/library/debian:12) ;;
    *) echo "build.sh: base image $base not found and not pullable" >&2; exit 1 ;;
  esac
  echo "build.sh: $base is neither local nor pullable: making it with debootstrap --variant=minbase bookworm from $mirror"
  command -v debootstrap >/dev/null 2>&1 || { echo "build.sh: needs debootstrap (apt-get install debootstrap) and root" >&2; exit 1; }
  root=$(mktemp -d /tmp/shearcell-base.XXXXXX)
  trap 'umount "$root/proc" 2>/dev/null; rm -rf "$root"' EXIT
  debootstrap --variant=minbase bookworm "$root" "$mirror" >"$root.log" 2>&1 \
    || { echo "build.sh: debootstrap failed, see $root.log" >&2; exit 1; }
  # debootstrap's sources.list has bookworm alone: add the updates and the security archive,
  # as the registry's debian:12 has them.
  printf 'deb %s bookworm main\ndeb %s bookworm-updates main\ndeb %s bookworm-security main\n' \
    "$mirror" "$mirror" "${DEBIAN_SECURITY_MIRROR:-http://deb.debian.org/debian-security}" \
    > "$root/etc/apt/sources.list"
  # ... and their updates in the base itself, as the registry's image has them: the image's
  # apt-get install would otherwise upgrade libc6 and the like in a layer of its own, on top
  # of the old copies (measured: 255 MB instead of under 250). No service starts in there.
  echo "build.sh: apt-get upgrade in the new base (bookworm-updates, bookworm-security)"
  cp /etc/resolv.conf "$root/etc/resolv.conf"
  printf '#!/bin/sh\nexit 101\n' > "$root/usr/sbin/policy-rc.d"; chmod 0755 "$root/usr/sbin/policy-rc.d"
  mount -t proc proc "$root/proc" 2>/dev/null || true
  chroot "$root" sh -c 'apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get -y -q upgrade' \
    >>"$root.log" 2>&1 || { echo "build.sh: apt-get upgrade in the base failed, see $root.log" >&2; exit 1; }
  umount "$root/proc" 2>/dev/null || true
  rm -f "$root/usr/sbin/policy-rc.d"; : > "$root/etc/resolv.conf"
  # apt-get update leaves two package caches of 40 MB each (measured) in /var/cache/apt.
  rm -rf "$root"/var/cache/apt/*.bin "$root"/var/cache/apt/archives/*.deb "$root"/var/lib/apt/lists/*
  # /dev, /proc and /sys empty: the container runtime provides them (and device nodes may not
  # unpack where the build runs unprivileged).
  tar -C "$root" --exclude='./dev/*' --exclude='./proc/*' --exclude='./sys/*' -cf "$root.tar" .
  case $builder in
    buildah)  # buildah has no import: a scratch container, the tree added (add unpacks a tar)
      ctr=$(buildah from scratch)
      buildah add --quiet "$ctr" "$root.tar" / >/dev/null
      buildah config --cmd /bin/bash --env PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin "$ctr"
      buildah commit --quiet --rm "$ctr" "$base" >/dev/null ;;
    *) $builder import --change 'CMD ["/bin/bash"]' "$root.tar" "$base" >/dev/null ;;
  esac
  rm -f "$root.tar"
  rm -rf "$root" "$root.log"; trap - EXIT
  echo "build.sh: imported $base"
fi

start=$(date +%s)
set -- --build-arg BASE="$base" ${JOBS:+--build-arg JOBS="$JOBS"} -f docker/Dockerfile -t "$tag" .
case $builder in
  docker) docker build "$@" ;;
  # --format docker keeps HEALTHCHECK (the OCI format has none); --isolation chroot works in
  # unprivileged sandboxes without user namespaces.
  podman) podman build --format docker "$@" ;;
  buildah) buildah bud --format docker --isolation "${BUILDAH_ISOLATION:-chroot}" --layers "$@" ;;
  *) echo "build.sh: unknown builder $builder" >&2; exit 1 ;;
esac
echo "build.sh: built $tag in $(( $(date +%s) - start )) s"
$builder images "$tag"
