#!/bin/sh
# The image's entrypoint. With no arguments, or arguments that begin with '-': shearcelld on
# ${SHEARCELL_BIND:-0.0.0.0} with its data root ${SHEARCELL_DATA_ROOT:-/data}, the arguments
# appended (--tls-cert, --curve-secret-key, --tokens-file, --insecure, ...). Anything else
# (shearcell simulate ..., sh) runs as given: the CLI, headless, in the same image.
#
# The token: SHEARCELL_TOKEN (shearcelld reads it itself) or SHEARCELL_TOKEN_FILE, a file that
# holds it (a docker or Kubernetes secret), read here so that it is in no command line.
# Beyond loopback shearcelld itself refuses to serve without TLS and CURVE unless given
# --insecure; this script adds neither, so that clear text is always the operator's choice.
set -eu

case "${1:-}" in
  ''|-*) ;;
  *) exec "$@" ;;
esac

if [ -n "${SHEARCELL_TOKEN_FILE:-}" ]; then
  [ -r "$SHEARCELL_TOKEN_FILE" ] || {
    echo "shearcelld-entrypoint: SHEARCELL_TOKEN_FILE=$SHEARCELL_TOKEN_FILE: not readable by uid $(id -u)" >&2
    exit 2
  }
  SHEARCELL_TOKEN=$(tr -d '\r\n' < "$SHEARCELL_TOKEN_FILE")
  [ -n "$SHEARCELL_TOKEN" ] || { echo "shearcelld-entrypoint: $SHEARCELL_TOKEN_FILE is empty" >&2; exit 2; }
  export SHEARCELL_TOKEN
fi

# The container's defaults, each unless the arguments name it (shearcelld takes a flag once).
# The HEALTHCHECK probes SHEARCELL_HTTP_PORT: set the port there, not with --http-port.
given() {
  flag=$1; shift
  for a; do case $a in "$flag"|"$flag="*) return 0 ;; esac; done
  return 1
}
given --http-port "$@" || set -- --http-port "${SHEARCELL_HTTP_PORT:-7600}" "$@"
given --data-root "$@" || set -- --data-root "${SHEARCELL_DATA_ROOT:-/data}" "$@"
given --bind "$@" || set -- --bind "${SHEARCELL_BIND:-0.0.0.0}" "$@"
exec /usr/local/bin/shearcelld "$@"
