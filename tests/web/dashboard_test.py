#!/usr/bin/env python3
"""The dashboard in a real browser (issue 16): headless Chromium (Debian `chromium`) driven
over the DevTools protocol (python3-websocket), against a real shearcelld with scoped tokens.

What must hold, in order:
 1. Without a token the page says that one is needed; with the admin token it shows the runs.
 2. A scene submitted from the page's form starts a run and the page moves to it; its strain
    card shows live values that increase, and the mu* chart is drawn.
 3. The pressure set from the control form is announced (generation 2 in effect) and the
    run's control is 1.5 in the API; switching the
    wall's drive to a stress ratio replaces I_g in the API and shows on the drive card; the
    stress control's charts (wall velocity, S/P applied against mu* measured, I_w) appear,
    the Flowing / Jammed condition as a card and as shaded periods; an S/P ramp started from the
    control form's protocol fields (a bad rate refused under its field first) is announced and
    shows its protocol, mu_start and mu_stop cards.
 4. The runs list shows the run; a bad scene shows its error next to the key it names.
 5. With the read-scope token the control form and Submit are hidden.
 6. The sweep view draws the run's point, and a run finished while it is open without a reload.
 7. The browser's console has no error of the page's own (exceptions, console.error, or log
    entries other than the HTTP error statuses the steps above provoke on purpose).
Screenshots of each view go to SCREENSHOT_DIR (kept as test artifacts).

  dashboard_test.py SHEARCELLD SCREENSHOT_DIR
Exit 77 (skipped) when chromium or python3-websocket is missing, except under CI=true."""
import base64
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request

CI = os.environ.get("CI") == "true"


def skip(why):
    if CI:
        print(f"FAIL: CI, but {why}")
        sys.exit(1)
    print(f"SKIPPED: {why}")
    sys.exit(77)


try:
    import websocket  # python3-websocket
except ImportError:
    skip("python3-websocket is missing")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
if not CHROMIUM:
    skip("chromium is missing")

ADMIN, READ = "admin-token-for-the-dashboard-test", "read-token-for-the-dashboard-test"


class Browser:
    """One page of a headless Chromium, over the DevTools protocol."""

    def __init__(self, workdir):
        self.profile = os.path.join(workdir, "chromium")
        args = [CHROMIUM, "--headless=new", "--disable-gpu", "--no-first-run",
                "--no-default-browser-check", "--remote-debugging-port=0",
                "--remote-allow-origins=*", f"--user-data-dir={self.profile}",
                "--window-size=1400,1000", "about:blank"]
        if os.geteuid() == 0:
            args.insert(1, "--no-sandbox")  # Chromium refuses to run as root with its sandbox
        self.process = subprocess.Popen(args, stdout=subprocess.DEVNULL,
                                        stderr=open(os.path.join(workdir, "chromium.log"), "w"))
        port_file = os.path.join(self.profile, "DevToolsActivePort")
        deadline = time.time() + 30
        while not os.path.exists(port_file) or not open(port_file).read().strip():
            if time.time() > deadline or self.process.poll() is not None:
                raise RuntimeError("chromium did not start: " +
                                   open(os.path.join(workdir, "chromium.log")).read()[-2000:])
            time.sleep(0.1)
        port = int(open(port_file).read().split()[0])
        targets = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list"))
        page = next(t for t in targets if t["type"] == "page")
        self.ws = websocket.create_connection(page["webSocketDebuggerUrl"], timeout=30)
        self.next_id = 0
        self.console = []  # (kind, text) of every console message, log entry and exception
        for domain in ("Page", "Runtime", "Log"):
            self.send(f"{domain}.enable")

    def send(self, method, **params):
        self.next_id += 1
        self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            message = json.loads(self.ws.recv())
            if message.get("id") == self.next_id:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                return message.get("result", {})
            self.event(message)

    def event(self, message):
        method, p = message.get("method"), message.get("params", {})
        if method == "Runtime.consoleAPICalled":
            text = " ".join(str(a.get("value", a.get("description", ""))) for a in p.get("args", []))
            self.console.append((f"console.{p.get('type')}", text))
        elif method == "Runtime.exceptionThrown":
            d = p.get("exceptionDetails", {})
            self.console.append(("exception", d.get("text", "") + " " +
                                 str(d.get("exception", {}).get("description", ""))))
        elif method == "Log.entryAdded":
            e = p.get("entry", {})
            self.console.append((f"log.{e.get('level')}.{e.get('source')}", e.get("text", "")))

    def evaluate(self, expression):
        r = self.send("Runtime.evaluate", expression=expression, awaitPromise=True, returnByValue=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expression}: {r['exceptionDetails']}")
        return r.get("result", {}).get("value")

    def navigate(self, url):
        self.send("Page.navigate", url=url)
        self.wait(lambda: self.evaluate("document.readyState") == "complete", f"load {url}")

    def wait(self, condition, what, timeout=60):
        deadline = time.time() + timeout
        while time.time() < deadline:
            try:
                if condition():
                    return
            except RuntimeError:
                pass
            time.sleep(0.25)
        try:  # what the page showed then, for the failure's reader
            shown = self.evaluate("location.hash + ' | notice: ' + "
                                  "((document.getElementById('notice') || {}).textContent || '') + "
                                  "' | ' + (document.getElementById('view') || document.body)"
                                  ".innerText.slice(0, 400)")
        except RuntimeError as e:
            shown = f"(not readable: {e})"
        raise AssertionError(f"timed out waiting for: {what}; page: {shown}; "
                             f"console: {self.console[-10:]}")

    def screenshot(self, path):
        data = self.send("Page.captureScreenshot", format="png", captureBeyondViewport=True)["data"]
        with open(path, "wb") as f:
            f.write(base64.b64decode(data))
        return path

    def close(self):
        try:
            self.ws.close()
        finally:
            self.process.terminate()
            try:
                self.process.wait(10)
            except subprocess.TimeoutExpired:
                self.process.kill()


def start_daemon(binary, workdir):
    tokens = os.path.join(workdir, "tokens")
    with open(tokens, "w") as f:
        f.write(f"admin {ADMIN} test-admin\nread {READ} test-reader\n")
    os.chmod(tokens, 0o600)  # the daemon refuses a tokens file others may read
    ports = os.path.join(workdir, "ports.json")
    log = open(os.path.join(workdir, "daemon.log"), "w")
    daemon = subprocess.Popen([binary, "--data-root", os.path.join(workdir, "data"),
                               "--http-port", "0", "--no-zmq", "--ports-file", ports,
                               "--tokens-file", tokens, "--workers", "1"],
                              stdout=log, stderr=subprocess.STDOUT)
    deadline = time.time() + 30
    while not os.path.exists(ports):
        if time.time() > deadline or daemon.poll() is not None:
            raise RuntimeError("shearcelld did not start: " +
                               open(os.path.join(workdir, "daemon.log")).read())
        time.sleep(0.1)
    time.sleep(0.1)
    return daemon, json.load(open(ports))["http"]


def api(port, path, token=ADMIN):
    request = urllib.request.Request(f"http://127.0.0.1:{port}{path}",
                                     headers={"Authorization": f"Bearer {token}"})
    return json.load(urllib.request.urlopen(request))


def main():
    binary, shots = sys.argv[1], sys.argv[2]
    os.makedirs(shots, exist_ok=True)
    workdir = tempfile.mkdtemp(prefix="shearcell_dashboard_")
    daemon, port = start_daemon(binary, workdir)
    browser = None
    base = f"http://127.0.0.1:{port}/"
    try:
        browser = Browser(workdir)
        js = browser.evaluate

        # 1. No token: the page says so. The admin token: the runs list.
        browser.navigate(base)
        browser.wait(lambda: "needs a token" in js("document.getElementById('notice').textContent"),
                     "the notice that a token is needed")
        js(f"document.getElementById('token').value = {json.dumps(ADMIN)};"
           "document.querySelector('#login button').click()")
        browser.wait(lambda: js("document.getElementById('who').textContent") == "scope: admin",
                     "the admin scope shown")
        browser.wait(lambda: js("!!document.getElementById('runs')"), "the runs table")
        browser.console.clear()  # the 401 of the first load was the point of step 1

        # 2. Submit from the form; live values.
        scene = {"name": "browser-test", "seed": 3, "grains": {"count": 100}, "cell": {"length": 10},
                 "preparation": {"window": 1},
                 "run": {"shear_strain": 300, "max_time": 100000, "flow": {"window": 2}}}
        js("location.hash = '#/submit'")
        browser.wait(lambda: js("!!document.getElementById('scene-text')"), "the submit form")
        js(f"document.getElementById('scene-text').value = {json.dumps(json.dumps(scene))};"
           "document.getElementById('scene-labels').value = 'lab=browser';"
           "document.getElementById('scene-submit').click()")
        browser.wait(lambda: js("location.hash").startswith("#/run/r-"), "the run page after submit")
        run_id = js("location.hash").split("/")[-1]
        strain = "parseFloat(document.querySelector('[data-card=strain] .v').textContent)"
        browser.wait(lambda: js(f"{strain} > 0.5"), "shearing shown on the strain card", 90)
        first = js(strain)
        browser.wait(lambda: js(f"{strain} > {first}"), "the strain card changing")
        browser.wait(lambda: js("!!document.querySelector('#chart-friction canvas')"), "the mu* chart")
        browser.wait(lambda: js("!!document.querySelector('#chart-height canvas')"), "the H chart")
        browser.wait(lambda: js("document.querySelector('[data-card=mu] .v').textContent") != "–",
                     "a live mu*")
        # The grains and the force network drawn from snapshot.vtu (its caption counts them).
        caption_strain = ("parseFloat((/^strain ([0-9.]+)/.exec("
                          "document.getElementById('snapshot-caption').textContent) || [0, 0])[1])")
        browser.wait(lambda: js(caption_strain) > 1, "a snapshot of the shear with its contacts", 60)
        caption = js("document.getElementById('snapshot-caption').textContent")
        counts = re.search(r"(\d+) grains \(walls grey\), (\d+) contacts", caption)
        assert counts and int(counts[1]) > 100 and int(counts[2]) > 50, caption  # 100 + walls
        browser.screenshot(os.path.join(shots, "run.png"))

        # 3. Set the pressure from the form: announced, and in the API.
        js("document.getElementById('set-pressure').value = '1.5';"
           "document.getElementById('set-submit').click()")
        # Announced whichever comes first, the status taking generation 2 or its control event.
        browser.wait(lambda: "generation 2 in effect" in js("document.getElementById('notice').textContent")
                     and "pressure 1.5" in js("document.getElementById('notice').textContent"),
                     "the pressure change announced")
        run = api(port, f"/v1/runs/{run_id}")
        assert run["spec"]["control"]["pressure"] == 1.5, run["spec"]["control"]
        assert run["metadata"]["generation"] == 2, run["metadata"]
        browser.wait(lambda: api(port, f"/v1/runs/{run_id}")["status"]["observed_generation"] == 2,
                     "the run taking generation 2")
        browser.wait(lambda: "generation 2" in js("document.getElementById('notice').textContent"),
                     "the announcement kept")
        time.sleep(2.5)  # a few more samples after the change, for the picture
        browser.screenshot(os.path.join(shots, "run-after-set.png"))
        # The wall's drive switched from I_g to a prescribed stress ratio: the patch's one key
        # replaces the other in the API, and the drive card says so once it is in effect.
        # S/P = 0.3, below this layer's mu* (about 0.35 at I_g = 0.1): the wall slows down and
        # the run goes on (well above mu* it would run away and fail the run).
        assert js("document.getElementById('set-drive').value") == "inertial_number"
        js("document.getElementById('set-drive').value = 'stress_ratio';"
           "document.getElementById('set-drive-value').value = '0.3';"
           "document.getElementById('set-submit').click()")
        browser.wait(lambda: api(port, f"/v1/runs/{run_id}")["status"]["observed_generation"] == 3,
                     "the run taking generation 3 (stress control)")
        control = api(port, f"/v1/runs/{run_id}")["spec"]["control"]
        assert control.get("stress_ratio") == 0.3 and "inertial_number" not in control, control
        browser.wait(lambda: js("document.querySelector('[data-card=drive] .v').textContent") == "S/P = 0.3",
                     "the drive card showing S/P")
        # Stress control on the page: against the shear time, the wall's velocity, the
        # applied S/P with the measured mu*, and the condition (card, shaded periods).
        card = "(document.querySelector('[data-card={}] .v') || {{}}).textContent || ''"
        browser.wait(lambda: js("!!document.querySelector('#chart-wall_velocity canvas')"),
                     "the wall velocity chart")
        browser.wait(lambda: js("!!document.querySelector('#chart-stress_ratio canvas')"),
                     "the S/P applied and mu* measured chart")
        assert not js("document.getElementById('stress-head').hidden")
        browser.wait(lambda: js(card.format("stress-ratio")) == "0.3000", "the applied S/P card")
        browser.wait(lambda: js(card.format("flow")).split(" ")[0] in ("Flowing", "Jammed"),
                     "the Flowing / Jammed card", 60)
        browser.wait(lambda: re.search(r"(flowing|jammed) [0-9.]+–[0-9.]+",
                                       js("document.getElementById('flow-band').textContent")),
                     "the condition's periods")
        assert js(card.format("wall-velocity")) not in ("", "–")
        # A down-ramp of S/P started live from the form's protocol fields (control.protocol):
        # first a rate out of range, refused under its field; then the ramp, announced, with
        # its cards and its thresholds once measured.
        fill = ("document.getElementById('set-protocol-kind').value = 'ramp';"
                "document.getElementById('set-protocol-kind').dispatchEvent(new Event('change'));"
                "for (const [k, v] of Object.entries({from: '0.3', to: '0.1', rate: '%s'})) {"
                "  const i = document.getElementById('set-protocol-' + k);"
                "  i.value = v; i.dispatchEvent(new Event('input')); }"
                "document.getElementById('set-submit').click()")
        rate_error = "document.querySelector('[data-error-for=\"control.protocol.rate\"]').textContent"
        js(fill % "5")
        browser.wait(lambda: "control.protocol.rate" in js(rate_error), "the rate's refusal under it")
        browser.screenshot(os.path.join(shots, "control-refused.png"))
        assert api(port, f"/v1/runs/{run_id}")["metadata"]["generation"] == 3
        js(fill % "0.05")
        browser.wait(lambda: api(port, f"/v1/runs/{run_id}")["status"]["observed_generation"] == 4,
                     "the run taking generation 4 (the ramp)")
        control = api(port, f"/v1/runs/{run_id}")["spec"]["control"]
        assert control["protocol"] == {"kind": "ramp", "from": 0.3, "to": 0.1, "rate": 0.05, "hold": 0}, control
        assert js(rate_error) == "", "the refusal cleared by the next send"
        browser.wait(lambda: "generation 4 in effect" in js("document.getElementById('notice').textContent")
                     and "S/P ramp 0.3 → 0.1" in js("document.getElementById('notice').textContent"),
                     "the ramp announced")
        browser.wait(lambda: js(card.format("protocol")) == "ramp 0.3 → 0.1", "the protocol card")
        browser.wait(lambda: js(card.format("drive")) == "S/P ramp 0.3 → 0.1", "the drive card")
        assert js("!!document.querySelector('[data-card=mu-start]')") and \
            js("!!document.querySelector('[data-card=mu-stop]')")
        browser.wait(lambda: "protocol ramp 0.3 → 0.1" in js(
            "document.getElementById('flow-band').textContent"), "the protocol under the charts")
        try:
            browser.wait(lambda: js(card.format("mu-stop")) not in ("", "–"), "mu_stop", 20)
            mu_stop = js(card.format("mu-stop"))
        except Exception:  # a packing already jammed at S/P = 0.3 has no flowing -> jammed
            mu_stop = "not measured"
        browser.screenshot(os.path.join(shots, "run-stress-control.png"))

        # 4. The runs list, then a bad scene.
        js("location.hash = '#/'")
        browser.wait(lambda: js(f"!!document.querySelector('tr[data-run={json.dumps(run_id)}]')"),
                     "the run in the list")
        row = js(f"document.querySelector('tr[data-run={json.dumps(run_id)}]').textContent")
        assert "lab=browser" in row, row
        # Its progress runs to run.max_time as well as to run.shear_strain.
        assert re.search(r"/ 300, time [0-9]+ / 100000", row), row
        browser.screenshot(os.path.join(shots, "runs.png"))
        js("location.hash = '#/submit'")
        browser.wait(lambda: js("!!document.getElementById('scene-text')"), "the submit form")
        js("document.getElementById('scene-text').value = JSON.stringify({grains: {count: -5}});"
           "document.getElementById('scene-submit').click()")
        browser.wait(lambda: "scene.grains.count" in js(
            "(document.querySelector('#scene-errors code') || {}).textContent || ''"),
            "the error named by its key")
        browser.screenshot(os.path.join(shots, "submit-error.png"))

        # 5. Read-only: no controls.
        js(f"document.getElementById('token').value = {json.dumps(READ)};"
           "document.querySelector('#login button').click()")
        browser.wait(lambda: js("document.getElementById('who').textContent") == "scope: read",
                     "the read scope shown")
        js(f"location.hash = '#/run/{run_id}'")
        browser.wait(lambda: js("!!document.getElementById('control')"), "the run page, read-only")
        assert js("document.getElementById('control').offsetParent === null"), "control form shown"
        assert js("document.querySelector('a[href=\"#/submit\"]').offsetParent === null"), "Submit shown"
        browser.wait(lambda: js(f"{strain} > 0"), "live values for a reader")
        browser.screenshot(os.path.join(shots, "run-read-only.png"))

        # 6. Sweep view (cancel the run first so it stops computing). It counts the runs with
        #    a value of I, and whether the stress-controlled run has one depends on how far its
        #    ramp got (cancelled once jammed, it may have none) and on when its final
        #    observables are stored: the view is held to the API's count, read each time.
        urllib.request.urlopen(urllib.request.Request(
            f"http://127.0.0.1:{port}/v1/runs/{run_id}:cancel", data=b"{}", method="POST",
            headers={"Authorization": f"Bearer {ADMIN}", "Content-Type": "application/json"}))

        def with_value():
            def value(r):
                bulk = (r["status"].get("observables") or {}).get("bulk") or {}
                return (bulk.get("inertial_number") or {}).get("value")
            return [r["metadata"]["id"] for r in api(port, "/v1/runs")["runs"]
                    if isinstance(value(r), (int, float)) and math.isfinite(value(r))]

        js("location.hash = '#/sweep'")
        fits = "(document.getElementById('sweep-fits') || {}).textContent || ''"
        browser.wait(lambda: js(fits).startswith(f"{len(with_value())} runs"),
                     "the sweep view counting the runs with a value of I")
        # A run that finishes while the view is open appears without a reload.
        short = dict(scene, name="browser-test-2", run={"shear_strain": 2})
        created = json.load(urllib.request.urlopen(urllib.request.Request(
            f"http://127.0.0.1:{port}/v1/runs", method="POST",
            data=json.dumps({"scene": short, "labels": {"lab": "browser"}}).encode(),
            headers={"Authorization": f"Bearer {ADMIN}", "Content-Type": "application/json"})))
        short_id = created["metadata"]["id"]

        def counted():
            names = with_value()
            return short_id in names and js(fits).startswith(f"{len(names)} runs")
        browser.wait(counted, "the view refreshed with the new run", 90)
        browser.wait(lambda: js("!!document.querySelector('#sweep-mu canvas')"), "the mu*(I) chart")
        browser.screenshot(os.path.join(shots, "sweep.png"))

        # 7. The console: nothing of the page's own. The 400 of the bad scene and the 403-free
        #    read-only view provoke only network log entries.
        own = [(k, t) for k, t in browser.console
               if k in ("exception", "console.error", "console.assert")
               or (k.startswith("log.error") and not k.endswith(".network"))]
        assert not own, f"console errors: {own}"
        network = [t for k, t in browser.console if k.startswith("log.error.network")]
        print(f"PASS: run {run_id}; mu_stop {mu_stop}; screenshots in {shots}; "
              f"expected network errors: {network}")
        return 0
    finally:
        if browser:
            browser.close()
        daemon.send_signal(signal.SIGTERM)
        try:
            daemon.wait(30)
        except subprocess.TimeoutExpired:
            daemon.kill()
        shutil.rmtree(workdir, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
