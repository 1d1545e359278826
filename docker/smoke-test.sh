#!/bin/sh
# Smoke test of a built image, with buildah (no docker daemon needed): docker/smoke-test.sh [TAG]
# (default shearcell). Each check prints PASS or FAIL; the exit status is the number of FAILs.
#  1. the image's config: entrypoint, exposed ports, HEALTHCHECK, user
#  2. shearcelld --help and shearcell --help from PATH (shearcelld-worker --help where the
#     build has it); no compiler and no -dev package inside
#  3. the entrypoint's default (beyond loopback, no TLS or CURVE) is refused by shearcelld
#  4. shearcell simulate of a small scene (examples/standard.json made short with --set)
#  5. shearcelld on loopback with a token, the HEALTHCHECK script, a run submitted with the CLI
#     and waited for
#  6. shearcelld as in production: 0.0.0.0 with TLS (a throwaway certificate), CURVE keys from
#     `shearcell keygen` and the token from a file; the HEALTHCHECK over HTTPS, a run over CURVE
# buildah run shares this machine's network (chroot isolation): the daemons take free ports
# (--http-port 0 ..., --ports-file) so that they collide with nothing here.
set -u
tag=${1:-shearcell}
fails=0
pass() { echo "PASS $1"; }
fail() { echo "FAIL $1"; fails=$((fails + 1)); }

work=$(mktemp -d /tmp/shearcell-smoke.XXXXXX)
chmod 0755 "$work"  # the container's user (uid 10001) reads the scripts mounted from here
ctr=$(buildah from --pull=never "$tag") || { echo "FAIL buildah from $tag"; exit 1; }
trap 'buildah rm "$ctr" >/dev/null 2>&1; rm -rf "$work"' EXIT
run() { buildah run --isolation chroot "$@"; }

# The short scene of the tests (tests/server/test_daemon.cc): 100 grains, L = 10, strain 0.5.
short="--set grains.count=100 --set cell.length=10 --set run.shear_strain=0.5"
scene=/usr/local/share/shearcell/examples/standard.json

# 1. The config as a runtime reads it (docker format: the HEALTHCHECK is kept).
buildah inspect --type image "$tag" > "$work/inspect.json"
if /usr/bin/python3 - "$work/inspect.json" <<'EOF'
import json, sys
c = json.load(open(sys.argv[1]))["Docker"]["config"]
assert c["Entrypoint"] == ["/usr/local/bin/shearcelld-entrypoint"], c["Entrypoint"]
assert sorted(c["ExposedPorts"]) == ["7600/tcp", "7601/tcp", "7602/tcp", "7603/tcp"], c["ExposedPorts"]
assert c["Healthcheck"]["Test"] == ["CMD", "/usr/local/bin/shearcell-healthcheck"], c.get("Healthcheck")
assert c["User"] == "shearcell", c["User"]
print("  entrypoint", c["Entrypoint"], "ports", sorted(c["ExposedPorts"]), "user", c["User"])
EOF
then pass "image config (entrypoint, EXPOSE 7600-7603, HEALTHCHECK, user)"; else fail "image config"; fi

# 2. The binaries on PATH; nothing of the build stage.
if run "$ctr" -- shearcelld --help > "$work/d.txt" 2>&1 && grep -q -- '--bind' "$work/d.txt"; then
  pass "shearcelld --help"; else fail "shearcelld --help"; cat "$work/d.txt"; fi
if run "$ctr" -- shearcell --help > "$work/c.txt" 2>&1 && grep -q simulate "$work/c.txt"; then
  pass "shearcell --help"; else fail "shearcell --help"; cat "$work/c.txt"; fi
run "$ctr" -- ls /usr/local/bin | sed 's/^/  /'
# The worker exists once the CMake project has the target; the Dockerfile takes it when it does.
if run "$ctr" -- sh -c 'command -v shearcelld-worker' > /dev/null 2>&1; then
  if run "$ctr" -- shearcelld-worker --help > "$work/w.txt" 2>&1; then pass "shearcelld-worker --help"
  else fail "shearcelld-worker --help"; cat "$work/w.txt"; fi
else echo "  (no shearcelld-worker: this source tree has no such target)"; fi
if run "$ctr" -- sh -c 'for c in cc gcc g++ c++ cmake make ld; do command -v $c && exit 1; done; dpkg-query -W -f "\${Package}\n" | grep -- "-dev$" && exit 1; exit 0'; then
  pass "no compiler, no -dev package"; else fail "no compiler, no -dev package (found the above)"; fi

# 3. The default command beyond loopback without TLS and CURVE: shearcelld refuses (exit 2).
run --env SHEARCELL_TOKEN=smoke "$ctr" -- shearcelld-entrypoint > "$work/refuse.txt" 2>&1
status=$?
if [ $status -ne 0 ] && grep -q 'refusing to serve' "$work/refuse.txt"; then
  pass "clear text beyond loopback refused (exit $status): $(head -n 1 "$work/refuse.txt")"
else fail "clear text beyond loopback not refused (exit $status)"; cat "$work/refuse.txt"; fi

# 4. A small offline run.
if run "$ctr" -- sh -c "shearcell simulate $scene $short --out /tmp/smoke --quiet && ls /tmp/smoke" \
    > "$work/sim.txt" 2>&1 && grep -q summary.json "$work/sim.txt"; then
  pass "shearcell simulate (100 grains, strain 0.5)"; sed 's/^/  /' "$work/sim.txt"
else fail "shearcell simulate"; cat "$work/sim.txt"; fi

# The daemon in the container, a client beside it; the script runs inside (sh of the image).
# $1: extra entrypoint flags, $2: client flags, $3: the token's environment.
cat > "$work/daemon-run.sh" <<'EOF'
set -u
flags=$1 client=$2
cd /tmp && rm -rf d && mkdir d
shearcelld-entrypoint --data-root /tmp/d/data --http-port 0 --zmq-control-port 0 \
  --zmq-data-port 0 --zmq-snapshot-port 0 --ports-file /tmp/d/ports.json $flags 2> /tmp/d/log &
pid=$!
i=0; while [ ! -f /tmp/d/ports.json ]; do
  kill -0 $pid 2>/dev/null && [ $i -lt 100 ] || { echo "shearcelld did not start"; cat /tmp/d/log; exit 1; }
  i=$((i + 1)); sleep 0.1
done
port() { sed -n "s/.*\"$1\": *\([0-9]*\).*/\1/p" /tmp/d/ports.json; }
SHEARCELL_HTTP_PORT=$(port http) shearcell-healthcheck && echo "healthcheck: /livez ok on port $(port http)" \
  || { echo "healthcheck failed"; kill $pid; exit 1; }
server=tcp://127.0.0.1:$(port zmq_control)
shearcell submit $SCENE $SHORT --wait --quiet --server $server $client > /tmp/d/result.txt
status=$?
cat /tmp/d/result.txt
shearcell list --server $server $client
kill -TERM $pid; wait $pid; echo "shearcelld exit $?"
grep -E 'listening|--insecure' /tmp/d/log | cut -c 1-200
exit $status
EOF

# 5. Loopback, the token from the environment.
if run -v "$work:/smoke:ro" --env SCENE="$scene" --env SHORT="$short" \
    --env SHEARCELL_BIND=127.0.0.1 --env SHEARCELL_TOKEN=smoke-token "$ctr" -- \
    sh /smoke/daemon-run.sh "" "" > "$work/loop.txt" 2>&1 && grep -q SUCCEEDED "$work/loop.txt"; then
  pass "shearcelld on loopback: healthcheck, submit --wait, list"; sed 's/^/  /' "$work/loop.txt"
else fail "shearcelld on loopback"; cat "$work/loop.txt"; fi

# 6. Beyond loopback, as docker/k8s/daemon.yaml runs it. The secrets belong to the image's user.
mkdir -p "$work/secrets"
openssl req -x509 -newkey rsa:2048 -nodes -days 1 -subj /CN=shearcelld -keyout "$work/secrets/tls.key" \
  -out "$work/secrets/tls.crt" > /dev/null 2>&1
printf 'smoke-token-from-a-file\n' > "$work/secrets/token"
chown -R 10001:10001 "$work/secrets"; chmod 0700 "$work/secrets"; chmod 0600 "$work/secrets"/*
run -v "$work/secrets:/secrets" "$ctr" -- sh -c \
  'shearcell keygen --out /secrets/server.key > /dev/null && shearcell keygen --out /secrets/client.key > /dev/null && cp /secrets/client.key.pub /secrets/authorized_keys' \
  > "$work/keys.txt" 2>&1 || { cat "$work/keys.txt"; }
if run -v "$work:/smoke:ro" -v "$work/secrets:/secrets:ro" --env SCENE="$scene" --env SHORT="$short" \
    --env SHEARCELL_TOKEN_FILE=/secrets/token "$ctr" -- sh /smoke/daemon-run.sh \
    "--tls-cert /secrets/tls.crt --tls-key /secrets/tls.key --curve-secret-key /secrets/server.key --curve-authorized-keys /secrets/authorized_keys" \
    "--token smoke-token-from-a-file --server-key /secrets/server.key.pub --client-key /secrets/client.key" \
    > "$work/tls.txt" 2>&1 && grep -q SUCCEEDED "$work/tls.txt"; then
  pass "shearcelld on 0.0.0.0 with TLS, CURVE, token file: healthcheck (HTTPS), submit --wait"
  sed 's/^/  /' "$work/tls.txt"
else fail "shearcelld on 0.0.0.0 with TLS and CURVE"; cat "$work/tls.txt"; fi

echo "smoke test of $tag: $([ $fails -eq 0 ] && echo PASS || echo "FAIL ($fails)")"
exit $fails
