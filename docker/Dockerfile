# shearcell's image: the daemon shearcelld (the entrypoint), the CLI shearcell and the worker
# shearcelld-worker (when the build has that target) on Debian 12, in two stages: a build stage
# with the compilers, and a runtime stage with only the shared libraries the binaries load.
# Build from the repository root with docker/build.sh (docker, podman or buildah; it makes the
# debian:12 base with debootstrap when no registry can be reached), or directly:
#   docker build -f docker/Dockerfile -t shearcell .
# Run it (docs/scale-out.md: the token, TLS and CURVE, the volume):
#   docker run -p 7600-7603:7600-7603 -v shearcell-data:/data -e SHEARCELL_TOKEN=... \
#     shearcell --tls-cert ... --tls-key ... --curve-secret-key ... --curve-authorized-keys ...
#   docker run --rm -v "$PWD/out:/out" shearcell shearcell simulate \
#     /usr/local/share/shearcell/examples/standard.json --out /out/standard

ARG BASE=debian:12

# ---- build: the Makefile's PACKAGES (compilers, -dev packages) and a Release build -----------
FROM ${BASE} AS build
# For apt-get while building; an ARG, so not in the image's environment.
ARG DEBIAN_FRONTEND=noninteractive
WORKDIR /src
# The Makefile alone first: `make deps` installs its PACKAGES in a layer that is kept while the
# Makefile is unchanged, so that a source change recompiles without reinstalling.
COPY Makefile ./
RUN apt-get update -q && apt-get install -y -q --no-install-recommends make \
 && make deps && rm -rf /var/lib/apt/lists/*
COPY . .
# A portable binary (the image may run on another CPU than the one that built it); no tests.
# The products go to /out/bin: shearcelld and shearcell, and shearcelld-worker where the
# CMake project has that target (a project without it builds the image all the same).
ARG JOBS=
RUN jobs="${JOBS:-$(nproc)}" \
 && make tools JOBS="$jobs" CMAKE_ARGS="-DSHEARCELL_NATIVE=OFF -DSHEARCELL_BUILD_TESTS=OFF" \
 && if cmake --build build --target help | grep -qw shearcelld-worker; then \
      cmake --build build -j "$jobs" --target shearcelld-worker; fi \
 && mkdir -p /out/bin \
 && for b in shearcelld shearcell shearcelld-worker; do \
      f=$(find build -name "$b" -type f -perm -u+x | head -n 1); \
      if [ -n "$f" ]; then strip -o "/out/bin/$b" "$f"; fi; done \
 && test -x /out/bin/shearcelld && test -x /out/bin/shearcell && ls -l /out/bin
# The runtime stage's packages: those that own the shared libraries the products load
# (ldd, then dpkg -S), so that the list follows the build instead of a hand-kept copy.
# Debian 12 is merged-/usr: ldd may name /lib/... where dpkg knows /usr/lib/..., hence both.
RUN for lib in $(ldd /out/bin/* | awk '$3 ~ /^\// { print $3 }' | sort -u); do \
      dpkg -S "$lib" 2>/dev/null || dpkg -S "/usr$lib" 2>/dev/null \
        || dpkg -S "$(readlink -f "$lib")" 2>/dev/null \
        || { echo "no package owns $lib" >&2; exit 1; }; \
    done | cut -d: -f1 | sort -u > /out/runtime-packages \
 && cat /out/runtime-packages

# ---- runtime: those packages, the binaries, the proto documents and the examples --------------
FROM ${BASE} AS runtime
# For apt-get while building; an ARG, so not in the image's environment.
ARG DEBIAN_FRONTEND=noninteractive
COPY --from=build /out/runtime-packages /usr/local/share/shearcell/runtime-packages
# curl is the HEALTHCHECK's (HTTP or HTTPS /livez); nothing else beyond the libraries. The
# packages' manuals, translations and documentation are left out (dpkg path-exclude), the
# copyright files kept; so are apt's lists and caches (78 MB of /var/cache/apt/*.bin, measured).
RUN printf '%s\n' 'path-exclude=/usr/share/doc/*' 'path-include=/usr/share/doc/*/copyright' \
      'path-exclude=/usr/share/man/*' 'path-exclude=/usr/share/info/*' \
      'path-exclude=/usr/share/locale/*' > /etc/dpkg/dpkg.cfg.d/shearcell-slim \
 && apt-get update -q \
 && apt-get install -y -q --no-install-recommends curl \
      $(cat /usr/local/share/shearcell/runtime-packages) libjs-dygraphs \
 && rm -rf /var/lib/apt/lists/* /var/cache/apt/*.bin /var/cache/apt/archives/*.deb \
 && useradd --system --uid 10001 --user-group --home-dir /data --shell /usr/sbin/nologin shearcell \
 && mkdir -p /data && chown shearcell:shearcell /data
COPY --from=build /out/bin/ /usr/local/bin/
COPY proto/ /usr/local/share/shearcell/proto/
COPY examples/ /usr/local/share/shearcell/examples/
COPY web/ /usr/local/share/shearcell/web/
COPY docker/entrypoint.sh /usr/local/bin/shearcelld-entrypoint
COPY docker/healthcheck.sh /usr/local/bin/shearcell-healthcheck
RUN chmod 0755 /usr/local/bin/shearcelld-entrypoint /usr/local/bin/shearcell-healthcheck
# openapi.json for GET /v1/openapi.json (the build's compiled-in path is the build stage's).
ENV SHEARCELL_PROTO_DIR=/usr/local/share/shearcell/proto
# REST (HTTP, or HTTPS with --tls-cert), ZeroMQ control (ROUTER), data (PUB), snapshot.
EXPOSE 7600 7601 7602 7603
VOLUME ["/data"]
WORKDIR /data
USER shearcell
HEALTHCHECK --interval=30s --timeout=5s --start-period=10s --retries=3 \
  CMD ["/usr/local/bin/shearcell-healthcheck"]
ENTRYPOINT ["/usr/local/bin/shearcelld-entrypoint"]
CMD []
