#!/bin/sh
# HEALTHCHECK: GET /livez on the daemon's REST port, HTTPS first, then HTTP (the script does not
# know which flags the daemon got). /livez needs no token; -k because a certificate names the
# service's host, not 127.0.0.1.
port=${SHEARCELL_HTTP_PORT:-7600}
curl -fsSk --max-time 2 -o /dev/null "https://127.0.0.1:$port/livez" 2>/dev/null \
  || exec curl -fsS --max-time 2 -o /dev/null "http://127.0.0.1:$port/livez"
