"""A client of shearcelld's REST API (proto/DAEMON.md, proto/openapi.json) for scripts and
notebooks: standard library HTTP, numpy for the tables and snapshots, pyzmq (optional) for the
ZeroMQ data and snapshot sockets.

Units are the scene's (proto/OUTPUTS.md): lengths in d (the mean grain diameter), masses in m
(the mean grain mass), time in T (the unit set by ``control.pressure``: T = sqrt(m/P) when the
pressure is 1); stresses and pressures in m/T^2, velocities in d/T, rates in 1/T, energies in
m d^2/T^2. Strain, solid fraction, friction (mu* = S/P) and the inertial number are
dimensionless.
"""

from __future__ import annotations

import http.client
import json
import os
import ssl
import time
import urllib.parse
import uuid
from pathlib import Path
from typing import Any, Callable, Dict, Iterable, Iterator, List, Mapping, Optional, Sequence, Union

from .errors import (ConnectionFailed, NotFound, PreconditionFailed, ProtocolError,
                     ShearcellError, error_from_problem)

#: States nothing leaves but delete.
TERMINAL_STATES = frozenset({"SUCCEEDED", "FAILED", "CANCELLED"})
#: Event kinds of ``/events`` (SSE ``event:`` names); ``resync`` when the replay was lost.
EVENT_KINDS = ("state", "control", "obs", "profile", "log", "resync")

Run = Dict[str, Any]
Scene = Union[Mapping[str, Any], str, os.PathLike]


def _etag_generation(value: Optional[str]) -> Optional[int]:
    if not value:
        return None
    value = value.strip()
    if value.startswith("W/"):
        value = value[2:]
    try:
        return int(value.strip('"'))
    except ValueError:
        return None


def _set_path(document: Dict[str, Any], path: str, value: Any) -> None:
    """Sets ``document[a][b][c] = value`` for ``path`` ``"a.b.c"``, making objects on the way."""
    keys = path.split(".")
    if not all(keys):
        raise ValueError(f"override {path!r}: expected KEY.PATH such as material.friction")
    node = document
    for i, key in enumerate(keys[:-1]):
        child = node.setdefault(key, {})
        if not isinstance(child, dict):
            raise ValueError(f"override {path}: {'.'.join(keys[:i + 1])} is not an object")
        node = child
    node[keys[-1]] = value


def load_scene(scene: Scene, overrides: Optional[Mapping[str, Any]] = None,
               name: Optional[str] = None) -> Dict[str, Any]:
    """A scene as a dict: ``scene`` itself (a copy), or the JSON file it names, with
    ``overrides`` (``{"material.friction": 0.3, "run.shear_strain": 5}``, as the CLI's
    ``--set``) and ``name`` applied. The daemon checks it."""
    if isinstance(scene, (str, os.PathLike)):
        with open(scene, encoding="utf-8") as f:
            document = json.load(f)
    else:
        document = json.loads(json.dumps(scene))
    if not isinstance(document, dict):
        raise ValueError("a scene is a JSON object")
    for path, value in (overrides or {}).items():
        _set_path(document, path, value)
    if name is not None:
        document["name"] = name
    return document


def label_selector(labels: Union[None, str, Mapping[str, str]]) -> Optional[str]:
    """``{"project": "demo", "ig": "0.1"}`` as the selector ``project=demo,ig=0.1``."""
    if labels is None or isinstance(labels, str):
        return labels
    return ",".join(f"{k}={v}" for k, v in labels.items())


def steady_condition(run: Mapping[str, Any]) -> Optional[Dict[str, Any]]:
    """The run's (or a state/v1 body's) SteadyState condition: ``{"status": "True" | "False" |
    "Unknown", "reason", "message", "since_strain"}``, or None."""
    status = run.get("status", {}) if isinstance(run, Mapping) else {}
    for condition in status.get("conditions", []) or []:
        if condition.get("type") == "SteadyState":
            return condition
    return None


class Client:
    """A connection to one shearcelld.

    Args:
        url: the REST base URL, ``http://127.0.0.1:7600`` by default (or ``$SHEARCELL_URL``);
            ``https://...`` for a daemon with ``--tls-cert``.
        token: the bearer token (or ``$SHEARCELL_TOKEN``); needed when the daemon has one.
        zmq: ``None``/``False``: REST only. ``True``: the ZeroMQ endpoints the daemon
            announces (``GET /v1``); a mapping ``{"data": "tcp://...", "snapshot": ...}``:
            those. With ZeroMQ, :meth:`snapshot` uses the snapshot socket, and
            :meth:`stream` follows many runs at once on the data socket.
        timeout: seconds to wait for each REST reply.
        ca_file: for HTTPS, the CA certificate that signed the daemon's (else the system's).
        ssl_context: for HTTPS, a context of your own (instead of ``ca_file``).

    Every method raises :class:`~shearcell_client.errors.ShearcellError` subclasses:
    ``NotFound`` (404), ``InvalidArgument`` (400, the message names the key), ...
    """

    def __init__(self, url: Optional[str] = None, token: Optional[str] = None,
                 zmq: Union[None, bool, Mapping[str, str]] = None, timeout: float = 30.0,
                 ca_file: Optional[str] = None, ssl_context: Optional[ssl.SSLContext] = None):
        url = url or os.environ.get("SHEARCELL_URL") or "http://127.0.0.1:7600"
        parts = urllib.parse.urlsplit(url)
        if parts.scheme not in ("http", "https") or not parts.hostname:
            raise ValueError(f"url {url!r}: expected http://HOST:PORT or https://HOST:PORT")
        self.url = url.rstrip("/")
        self._https = parts.scheme == "https"
        self._host = parts.hostname
        self._port = parts.port or (443 if self._https else 80)
        self._prefix = parts.path.rstrip("/")
        self.token = token if token is not None else os.environ.get("SHEARCELL_TOKEN") or None
        self.timeout = timeout
        self._ssl = ssl_context
        if self._https and self._ssl is None:
            self._ssl = ssl.create_default_context(cafile=ca_file)
        self._etags: Dict[str, int] = {}
        self._zmq_option = zmq
        self._zmq_endpoints: Optional[Dict[str, str]] = None
        self._zmq_context = None

    def __repr__(self) -> str:
        return f"Client({self.url!r}{', zmq' if self._zmq_option else ''})"

    # -----------------------------------------------------------------------------------------
    # HTTP

    def _connection(self, timeout: Optional[float] = None) -> http.client.HTTPConnection:
        t = self.timeout if timeout is None else timeout
        if self._https:
            return http.client.HTTPSConnection(self._host, self._port, timeout=t,
                                               context=self._ssl)
        return http.client.HTTPConnection(self._host, self._port, timeout=t)

    def _headers(self, extra: Optional[Mapping[str, str]] = None) -> Dict[str, str]:
        headers = {"Accept": "application/json", "User-Agent": "shearcell-python/0.1"}
        if self.token:
            headers["Authorization"] = f"Bearer {self.token}"
        headers.update(extra or {})
        return headers

    def _target(self, path: str, query: Optional[Mapping[str, Any]] = None) -> str:
        target = self._prefix + path
        if query:
            items = {k: v for k, v in query.items() if v is not None}
            if items:
                target += "?" + urllib.parse.urlencode(items)
        return target

    def _raise_for(self, status: int, headers: http.client.HTTPMessage, data: bytes) -> None:
        try:
            problem = json.loads(data.decode("utf-8")) if data else {}
        except ValueError:
            problem = {"detail": data.decode("utf-8", "replace")[:300]}
        retry_after = headers.get("Retry-After")
        try:
            retry = float(retry_after) if retry_after else None
        except ValueError:
            retry = None
        raise error_from_problem(problem, status, retry)

    def _request(self, method: str, path: str, *, body: Any = None,
                 query: Optional[Mapping[str, Any]] = None,
                 headers: Optional[Mapping[str, str]] = None,
                 content_type: str = "application/json"):
        """(status, headers, bytes) of one request on a fresh connection; errors raised."""
        payload = None
        extra = dict(headers or {})
        if body is not None:
            payload = body if isinstance(body, bytes) else json.dumps(body).encode("utf-8")
            extra["Content-Type"] = content_type
        conn = self._connection()
        try:
            conn.request(method, self._target(path, query), body=payload,
                         headers=self._headers(extra))
            response = conn.getresponse()
            data = response.read()
        except (OSError, http.client.HTTPException) as e:
            raise ConnectionFailed(f"{method} {self.url}{path}: {e.__class__.__name__}: {e}") \
                from None
        finally:
            conn.close()
        if response.status >= 400:
            self._raise_for(response.status, response.headers, data)
        return response.status, response.headers, data

    def _json(self, method: str, path: str, **kwargs) -> Any:
        status, headers, data = self._request(method, path, **kwargs)
        if not data:
            return None
        try:
            document = json.loads(data.decode("utf-8"))
        except ValueError as e:
            raise ProtocolError(f"{method} {path}: a reply that is not JSON ({e})") from None
        self._remember(document, headers)
        return document

    def _remember(self, document: Any, headers: Optional[http.client.HTTPMessage] = None) -> None:
        """Keeps each run's last seen generation (its ETag) for :meth:`set`."""
        if isinstance(document, dict) and document.get("format") == "shearcell/run/v1":
            meta = document.get("metadata", {})
            generation = _etag_generation(headers.get("ETag")) if headers else None
            if generation is None:
                generation = meta.get("generation")
            if meta.get("id") and isinstance(generation, int):
                self._etags[meta["id"]] = generation

    # -----------------------------------------------------------------------------------------
    # The service

    def info(self) -> Dict[str, Any]:
        """``GET /v1``: version, protocols, formats and the ZeroMQ endpoints."""
        return self._json("GET", "/v1")

    def metrics(self) -> str:
        """``GET /metrics``: the daemon's Prometheus text (runs by state, steps per second,
        requests by route and status, ...)."""
        return self._request("GET", "/metrics")[2].decode("utf-8")

    def ready(self) -> bool:
        """Whether ``/readyz`` answers 200 (never authenticated)."""
        try:
            self._request("GET", "/readyz")
            return True
        except ShearcellError:
            return False

    # -----------------------------------------------------------------------------------------
    # Runs

    def submit(self, scene: Scene, labels: Optional[Mapping[str, str]] = None,
               name: Optional[str] = None, overrides: Optional[Mapping[str, Any]] = None,
               request_id: Optional[str] = None, wait: Union[bool, str] = False,
               timeout: Optional[float] = None) -> Run:
        """Submits a run (``POST /v1/runs``) and returns the run resource.

        Args:
            scene: the scene (a dict, proto/scene.schema.json) or the path of its JSON file.
            labels: ``{"project": "demo"}`` (keys ``[a-z0-9]...``, at most 32).
            name: sets the scene's ``name``.
            overrides: ``{"KEY.PATH": value}`` applied to the scene first, as the CLI's
                ``--set`` (``{"run.shear_strain": 5, "control.pressure": 2}``).
            request_id: makes the submission idempotent (a second submit with it returns the
                first run); one is made up when not given, so that a retry after a dropped
                connection never creates a second run.
            wait: ``True`` (or ``"done"``): returns once the run is SUCCEEDED, FAILED or
                CANCELLED; ``"steady"``: once it is steady or done (see :meth:`wait`).
            timeout: with ``wait``, seconds to wait at most (None: no limit).
        """
        body = {"scene": load_scene(scene, overrides, name), "labels": dict(labels or {}),
                "request_id": request_id or "py-" + uuid.uuid4().hex}
        try:
            run = self._json("POST", "/v1/runs", body=body)
        except ConnectionFailed:
            time.sleep(0.5)
            run = self._json("POST", "/v1/runs", body=body)  # the same request_id: no double
        if wait:
            return self.wait(run["metadata"]["id"], until="steady" if wait == "steady" else "done",
                             timeout=timeout)
        return run

    def list(self, state: Optional[str] = None,
             labels: Union[None, str, Mapping[str, str]] = None,
             limit: Optional[int] = None) -> List[Run]:
        """The runs (``GET /v1/runs``, every page), newest first as the daemon lists them.

        Args:
            state: only runs in this state (``"RUNNING"``, ``"succeeded"``, ...).
            labels: only runs carrying all these labels (a dict, or ``"k=v,k2=v2"``).
            limit: at most this many runs.
        """
        runs: List[Run] = []
        token = None
        while True:
            page_size = 1000 if limit is None else max(1, min(1000, limit - len(runs)))
            page = self._json("GET", "/v1/runs", query={
                "state": state.upper() if state else None, "label_selector": label_selector(labels),
                "limit": page_size, "page_token": token})
            for run in page.get("runs", []):
                self._remember(run)
                runs.append(run)
            token = page.get("next_page_token") or None
            if not token or (limit is not None and len(runs) >= limit):
                return runs if limit is None else runs[:limit]

    def get(self, run_id: str) -> Run:
        """The run resource (``GET /v1/runs/{id}``): ``metadata`` (``generation``: the ETag),
        ``spec`` (``scene``, ``control``), ``status`` (``state``, ``phase``, ``step``, ``time``
        in T, ``strain``, ``observed_generation``, ``conditions``, ``observables``, ...)."""
        return self._json("GET", f"/v1/runs/{run_id}")

    def state(self, run_id: str) -> str:
        """The run's state: PENDING, RUNNING, PAUSED, SUCCEEDED, FAILED or CANCELLED."""
        return self.get(run_id)["status"]["state"]

    def set(self, run_id: str, pressure: Optional[float] = None,
            wall_velocity: Optional[float] = None, inertial_number: Optional[float] = None,
            gravity: Optional[float] = None, *, velocity: Optional[float] = None,
            shear_stress: Optional[float] = None, stress_ratio: Optional[float] = None,
            protocol: Any = None,
            if_generation: Optional[int] = None, wait: bool = False,
            timeout: float = 60.0) -> Run:
        """Changes a run's setpoints (``PATCH /v1/runs/{id}``, a merge patch of
        ``spec.control``); they take effect at the worker's next step boundary.

        Args:
            pressure: the wall pressure P, m/T^2 (> 0).
            wall_velocity: the moving wall's velocity, d/T (clears ``inertial_number``).
                ``velocity`` is the same (the CLI's ``--velocity``).
            inertial_number: the target inertial number I, in (0, 10] (clears
                ``wall_velocity``; turned into a wall velocity with the height then).
            gravity: g >= 0, d/T^2.
            shear_stress: the shear stress S on the moving wall, m/T^2 (>= 0, S/P <= 10):
                stress control, the wall keeps its velocity and then moves under
                M dV/dt = L (S - S_w); clears the other drives.
            stress_ratio: S/P on the moving wall, in [0, 10]: stress control with
                S = (S/P) P; clears the other drives.
            protocol: an S/P protocol from the step the change takes effect
                (``control.protocol``): a dict as the scene's ``run.protocol``
                (``{"kind": "ramp", "from": 0.1, "to": 0.6, "rate": 0.001, "hold": 0}``,
                ``kind`` ramp or step), the drive then ``stress_ratio`` = its ``from``;
                ``False`` ends the one in force. A later patch that leaves it out keeps it.
            if_generation: apply only while the run is at this generation (412
                ``PreconditionFailed`` otherwise, not retried). Without it the patch carries
                ``If-Match`` with the generation this client last saw of the run (fetched
                when it saw none); on 412 (someone changed the run in between) it fetches the
                run again and retries once.
            wait: return once the worker uses the new setpoints
                (``status.observed_generation`` >= the new generation) or the run is not
                RUNNING (then they apply when it runs again).
            timeout: with ``wait``, seconds to wait at most (``TimeoutError`` after).

        Returns the run resource as the PATCH answered it (``metadata.generation`` bumped when
        anything changed); with ``wait``, as it is once applied.
        """
        if velocity is not None:
            if wall_velocity is not None and wall_velocity != velocity:
                raise ValueError("give wall_velocity or velocity, not both")
            wall_velocity = velocity
        drives = [k for k, v in (("wall_velocity", wall_velocity),
                                 ("inertial_number", inertial_number),
                                 ("shear_stress", shear_stress), ("stress_ratio", stress_ratio),
                                 ("protocol", protocol or None))
                  if v is not None]
        if len(drives) > 1:
            raise ValueError(f"give one of wall_velocity, inertial_number, shear_stress, "
                             f"stress_ratio, protocol, not {' and '.join(drives)}")
        patch = {k: v for k, v in (("pressure", pressure), ("wall_velocity", wall_velocity),
                                   ("inertial_number", inertial_number),
                                   ("shear_stress", shear_stress),
                                   ("stress_ratio", stress_ratio), ("gravity", gravity))
                 if v is not None}
        if protocol is False:
            patch["protocol"] = None
        elif protocol is not None:
            patch["protocol"] = dict(protocol)
        if not patch:
            raise ValueError("set: give at least one of pressure, wall_velocity, "
                             "inertial_number, shear_stress, stress_ratio, protocol, gravity")

        def patch_at(generation: int) -> Run:
            return self._json("PATCH", f"/v1/runs/{run_id}", body=patch,
                              content_type="application/merge-patch+json",
                              headers={"If-Match": f'"{generation}"'})

        if if_generation is not None:
            run = patch_at(if_generation)
        else:
            generation = self._etags.get(run_id)
            if generation is None:
                self.get(run_id)
                generation = self._etags[run_id]
            try:
                run = patch_at(generation)
            except PreconditionFailed:
                self.get(run_id)
                run = patch_at(self._etags[run_id])
        if not wait:
            return run
        target = run["metadata"]["generation"]
        deadline = time.monotonic() + timeout
        while True:
            if run["status"]["state"] != "RUNNING" or \
                    run["status"].get("observed_generation", 0) >= target:
                return run
            if time.monotonic() > deadline:
                raise TimeoutError(f"{run_id}: generation {target} not applied within {timeout} s")
            time.sleep(0.05)
            run = self.get(run_id)

    def pause(self, run_id: str) -> Run:
        """Pauses a RUNNING or PENDING run (a RUNNING one at its next checkpoint)."""
        return self._json("POST", f"/v1/runs/{run_id}:pause")

    def resume(self, run_id: str) -> Run:
        """Resumes a PAUSED run from its checkpoint."""
        return self._json("POST", f"/v1/runs/{run_id}:resume")

    def cancel(self, run_id: str) -> Run:
        """Cancels a PENDING, RUNNING or PAUSED run; its files so far are kept."""
        return self._json("POST", f"/v1/runs/{run_id}:cancel")

    def delete(self, run_id: str) -> None:
        """Deletes a run and its files (a running one stops at its next slice boundary)."""
        self._request("DELETE", f"/v1/runs/{run_id}")
        self._etags.pop(run_id, None)

    def wait(self, run_id: str, until: str = "done", timeout: Optional[float] = None,
             poll: float = 0.25,
             progress: Optional[Callable[[Run], None]] = None) -> Run:
        """Polls the run until it is done (SUCCEEDED, FAILED or CANCELLED) or, with
        ``until="steady"``, steady (SteadyState True) or done; the run then. ``progress(run)``
        is called at each poll. ``TimeoutError`` after ``timeout`` seconds."""
        if until not in ("done", "steady"):
            raise ValueError("until: expected 'done' or 'steady'")
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            run = self.get(run_id)
            if progress:
                progress(run)
            if run["status"]["state"] in TERMINAL_STATES:
                return run
            if until == "steady" and (steady_condition(run) or {}).get("status") == "True":
                return run
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError(f"{run_id} still {run['status']['state']} after {timeout} s")
            time.sleep(poll)

    # -----------------------------------------------------------------------------------------
    # Following a run

    def watch(self, run_id: str, kinds: Optional[Iterable[str]] = None,
              last_event_id: Optional[int] = None, reconnect: bool = True,
              read_timeout: float = 45.0, give_up_after: float = 60.0) -> "Watch":
        """Follows a run's events (``GET /v1/runs/{id}/events``, Server-Sent Events) as an
        iterator of dicts, until the run is terminal (SUCCEEDED, FAILED or CANCELLED) and its
        last events are out, or the run is deleted.

        Each event is ``{"kind", "event_id", "header", **body}``: ``kind`` one of ``state``
        (body: ``status``, ``control``), ``control`` (a setpoint change took effect:
        ``generation``, ``step``, ``time`` in T, ``strain``, ``control``, ``source``), ``obs``
        (a sample: ``strain``, ``height`` d, ``kinetic_energy`` m d^2/T^2,
        ``solid_fraction``, ``friction`` mu* of the central layer, ``coordination``,
        ``wall_pressure`` and ``wall_shear_stress`` m/T^2, ``steady``, ``wall_velocity`` d/T,
        ``stress_ratio`` the applied S/P (None under velocity control),
        ``wall_inertial_number`` and ``flow``: ``flowing``, ``jammed`` or ``unknown``;
        under stress control time samples too, their bulk values None), ``profile`` (the
        profile/v1 arrays), ``log`` (``level``, ``source``, ``message``) or ``resync`` (the
        events after ``last_event_id`` were no longer buffered: the next state is current,
        samples in between are in :meth:`observables`). ``header`` is the ZeroMQ envelope
        (``seq``, ``generation``, ``step``, ``sim_time`` in T, ``wall_time``).

        The first event is the current state; with ``last_event_id`` the events after that
        one instead (a replay from the daemon's buffer). A dropped connection is resumed with
        ``Last-Event-ID`` (``reconnect``), so no event is lost or repeated; after
        ``give_up_after`` seconds without reaching the daemon it raises ``ConnectionFailed``.
        A stream silent for ``read_timeout`` seconds (the daemon sends a heartbeat every
        15 s) counts as dropped.

        Args:
            kinds: only these kinds (e.g. ``("obs", "control")``); the end is still found.

        The returned :class:`Watch` also tells ``last_event_id``, ``reconnects``, ``state``
        (the last state body) and ``terminal``; ``close()`` stops it.
        """
        return Watch(self, run_id, kinds, last_event_id, reconnect, read_timeout, give_up_after)

    def _open_events(self, run_id: str, last_event_id: Optional[int], read_timeout: float):
        conn = self._connection(read_timeout)
        headers = self._headers({"Accept": "text/event-stream"})
        if last_event_id is not None:
            headers["Last-Event-ID"] = str(last_event_id)
        try:
            conn.request("GET", self._target(f"/v1/runs/{run_id}/events"), headers=headers)
            response = conn.getresponse()
        except (OSError, http.client.HTTPException) as e:
            conn.close()
            raise ConnectionFailed(f"GET {self.url}/v1/runs/{run_id}/events: {e}") from None
        if response.status >= 400:
            data = response.read()
            conn.close()
            self._raise_for(response.status, response.headers, data)
        return conn, response

    # -----------------------------------------------------------------------------------------
    # Data

    def observables(self, run_id: str, since_step: int = 0):
        """The shear samples so far (``GET /v1/runs/{id}/observables``, every page) as a
        :class:`~shearcell_client.tables.Table`: ``step``, ``time`` (T), then obs/v1's keys
        (``strain``, ``height`` d, ``kinetic_energy`` m d^2/T^2, ``solid_fraction``,
        ``friction``, ``coordination``, ``wall_pressure`` m/T^2, ``wall_shear_stress``
        m/T^2, ``steady``, ``wall_velocity`` d/T, ``stress_ratio`` (the applied S/P, nan
        under velocity control), ``wall_inertial_number``, ``flow`` (``flowing``,
        ``jammed`` or ``unknown``)). ``meta["next_since_step"]`` continues it later."""
        from .tables import OBSERVABLE_UNITS, from_json_columns
        columns: Dict[str, list] = {}
        step = since_step
        while True:
            page = self._json("GET", f"/v1/runs/{run_id}/observables",
                              query={"since_step": step, "format": "json"})
            rows = 0
            for name, values in page["columns"].items():
                columns.setdefault(name, []).extend(values)
                rows = len(values)
            if rows == 0 or page["next_since_step"] == step:
                break
            step = page["next_since_step"]
        return from_json_columns(columns, OBSERVABLE_UNITS,
                                 {"run": run_id, "since_step": since_step, "next_since_step": step})

    def file(self, run_id: str, name: str) -> bytes:
        """One of the run's files, byte for byte (``GET /v1/runs/{id}/files/{name}``):
        ``timeseries.csv``, ``profiles.csv``, ``angular.csv``, ``summary.json``,
        ``snapshot.vtk``, ``snapshot.vtu`` (proto/OUTPUTS.md). ``NotFound`` while absent
        (summary.json, profiles.csv and angular.csv appear when the run ends)."""
        return self._request("GET", f"/v1/runs/{run_id}/files/{urllib.parse.quote(name)}")[2]

    def files(self, run_id: str) -> List[Dict[str, Any]]:
        """The files the daemon serves for the run: ``[{name, media_type, available}]``."""
        return self._json("GET", f"/v1/runs/{run_id}/files")["files"]

    def series(self, run_id: str):
        """timeseries.csv as a :class:`~shearcell_client.tables.Table`, one entry per row
        (preparation rows included, every ``run.sample_every_time``; shear rows every
        ``run.sample_every_strain``, and under stress control every ``run.sample_every_time``
        as well): ``step``, ``time`` (T), ``phase`` (``compression`` or
        ``shear``), ``shear_strain``, ``height`` (d), ``wall_pressure``, ``wall_shear_stress``
        (m/T^2), ``wall_velocity`` (d/T), ``kinetic_energy`` (m d^2/T^2), ``solid_fraction``,
        ``contacts``, ``bulk_solid_fraction``, ``bulk_friction``, ``bulk_inertial_number``,
        ``coordination`` (nan while compressing, and in the time samples of a stress-controlled
        run), ``steady``, ``stress_ratio`` (the applied S/P, nan under velocity control),
        ``wall_inertial_number`` and ``flow`` (``flowing``, ``jammed`` or ``unknown``:
        proto/OUTPUTS.md). Live while the run goes on."""
        from .tables import parse_csv
        return parse_csv(self.file(run_id, "timeseries.csv").decode("utf-8"))

    def profiles(self, run_id: str):
        """The latest time-averaged profiles along y (``GET .../profiles/latest``, profile/v1)
        as a :class:`~shearcell_client.tables.Table`, one entry per bin of
        ``observables.bin_width``: ``y`` (d), ``solid_fraction``, ``velocity_x``,
        ``velocity_y`` (d/T), ``shear_rate``, ``rotation`` (1/T), ``velocity_fluctuation``
        (d/T), ``rotation_fluctuation`` (1/T), the stresses ``contact_*``, ``kinetic_*``,
        ``sigma_*``, ``pressure``, ``shear_stress`` (m/T^2), ``inertial_number``,
        ``friction``; ``meta``: ``from_strain``, ``to_strain``, ``samples``,
        ``averaged_over`` (``steady`` or ``provisional``). ``NotFound`` before the first."""
        from .tables import PROFILE_UNITS, from_json_columns
        body = self._json("GET", f"/v1/runs/{run_id}/profiles/latest")
        meta = {k: v for k, v in body.items() if not isinstance(v, list)}
        return from_json_columns({k: v for k, v in body.items() if isinstance(v, list)},
                                 PROFILE_UNITS, meta)

    def angular(self, run_id: str):
        """angular.csv (once the run ended): ``phi`` (rad), ``rho``, ``zeta_n``, ``zeta_t``
        (1/rad), ``xi_n``, ``xi_t``, as a :class:`~shearcell_client.tables.Table`."""
        from .tables import parse_csv
        return parse_csv(self.file(run_id, "angular.csv").decode("utf-8"))

    def summary(self, run_id: str) -> Dict[str, Any]:
        """summary.json (``shearcell/summary/v4``, proto/OUTPUTS.md), once the run ended."""
        return json.loads(self.file(run_id, "summary.json").decode("utf-8"))

    def logs(self, run_id: str, tail: Optional[int] = None) -> List[Dict[str, Any]]:
        """The run's log messages, oldest first (the last ``tail`` ones)."""
        return self._json("GET", f"/v1/runs/{run_id}/logs", query={"tail": tail})["items"]

    def snapshot(self, run_id: str, contacts: bool = False):
        """The run's grains as a :class:`~shearcell_client.snapshot.Snapshot` of numpy arrays
        (x, y in d; vx, vy in d/T; omega in 1/T; radius in d).

        Without ``contacts``: the flowing grains now (``grains.count`` of them), from the
        ZeroMQ snapshot socket when the client has ZeroMQ, else ``GET .../snapshot``; with
        step, time (T), cell length and height (d). ``Conflict`` while the run has no grains
        yet (PENDING, never started).

        With ``contacts``: snapshot.vtu, every grain with the walls' after the flowing ones
        (``kind`` 0 flowing, 1 fixed wall, 2 moving wall) and the contact network
        (``contacts`` pairs of indices, ``normal_force``, ``tangential_force`` m d/T^2,
        ``sliding``): the final state of a run that ended, else the grains as the worker last
        wrote them."""
        from . import snapshot as snapshots
        if contacts:
            return snapshots.from_vtu(run_id, self.file(run_id, "snapshot.vtu").decode("utf-8"))
        endpoints = self._endpoints()
        if endpoints and endpoints.get("snapshot"):
            from . import zmq_api
            head, body, frames = zmq_api.get_snapshot(self._context(), endpoints["snapshot"],
                                                      self.token, run_id, self.timeout)
            return snapshots.from_frames(run_id, head, body, frames)
        document = self._json("GET", f"/v1/runs/{run_id}/snapshot")
        return snapshots.from_columns(run_id, document["body"], document["columns"],
                                      document.get("step"), document.get("time"))

    def fetch(self, run_id: str, directory: Union[str, os.PathLike]) -> List[Path]:
        """Writes the run's files into ``directory`` as ``shearcell fetch`` does
        (proto/OUTPUTS.md): ``run.json`` (the run resource) and every file the daemon has now,
        byte for byte. For a run that has not ended, ``summary.json`` is derived from the run
        resource (format ``shearcell/fetch-summary/v1``) and ``profiles.csv`` from the latest
        profile. Returns the paths written."""
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        run = self.get(run_id)
        contents: Dict[str, bytes] = {}
        for entry in self.files(run_id):
            if not entry.get("available"):
                continue
            try:
                contents[entry["name"]] = self.file(run_id, entry["name"])
            except NotFound:
                pass  # gone since the listing (a run just deleted, a summary being written)
        if "summary.json" not in contents:
            series = contents.get("timeseries.csv", b"").decode("utf-8")
            contents["summary.json"] = (json.dumps(_derived_summary(run, series), indent=2)
                                        + "\n").encode("utf-8")
        if "profiles.csv" not in contents:
            try:
                profile = self._json("GET", f"/v1/runs/{run_id}/profiles/latest")
                contents["profiles.csv"] = _profiles_csv(profile).encode("utf-8")
            except NotFound:
                pass
        written = []
        for name, data in [("run.json", (json.dumps(run, indent=2) + "\n").encode("utf-8"))] + \
                sorted(contents.items()):
            path = out / name
            temporary = path.with_name(path.name + ".tmp")
            temporary.write_bytes(data)
            os.replace(temporary, path)
            written.append(path)
        return written

    # -----------------------------------------------------------------------------------------
    # ZeroMQ

    def _endpoints(self) -> Optional[Dict[str, str]]:
        if not self._zmq_option:
            return None
        if self._zmq_endpoints is None:
            if isinstance(self._zmq_option, Mapping):
                self._zmq_endpoints = dict(self._zmq_option)
            else:
                self._zmq_endpoints = dict(self.info().get("zmq") or {})
                if not self._zmq_endpoints:
                    raise ShearcellError("the daemon serves no ZeroMQ (--no-zmq)")
        return self._zmq_endpoints

    def _context(self):
        if self._zmq_context is None:
            import zmq
            self._zmq_context = zmq.Context()
        return self._zmq_context

    def stream(self, runs: Union[None, str, Sequence[str]] = None,
               kinds: Optional[Iterable[str]] = None, until_terminal: bool = True,
               idle_timeout: Optional[float] = None) -> Iterator[Dict[str, Any]]:
        """Follows several runs at once (or every run: ``runs=None``) on the ZeroMQ data
        socket, which REST's per-run ``/events`` does not: a generator of the published
        messages as dicts ``{"kind", "topic", "run", "seq", "header", **body}`` (kinds as in
        :meth:`watch`, plus ``heartbeat`` with ``kinds`` naming it, and ``gap`` where a
        topic's ``seq`` jumped: messages lost, fetch the samples with :meth:`observables`).

        Ends, with ``until_terminal`` and named ``runs``, once every one of them is terminal
        (those already terminal are not waited for), or after ``idle_timeout`` seconds
        without a message. Needs the client made with ``zmq=True`` (or endpoints) and pyzmq.
        A subscriber that joins late misses what was published before (Clone pattern:
        :meth:`get` and :meth:`observables` give the state and the samples so far).
        """
        from . import zmq_api
        endpoints = self._endpoints()
        if not endpoints or not endpoints.get("data"):
            raise ShearcellError("stream() needs ZeroMQ: Client(..., zmq=True)")
        if isinstance(runs, str):
            runs = [runs]
        kinds = set(kinds) if kinds is not None else {"state", "control", "obs", "profile",
                                                     "log", "gap"}
        topics = [f"r/{r}/" for r in runs] if runs else ["r/"]
        if "heartbeat" in kinds:
            topics.append("sys/hb/")
        pending = set(runs or []) if until_terminal else set()
        last_check = [time.monotonic() - 1.5]  # the first look about 0.5 s after subscribing

        def check_rest() -> None:
            for run_id in list(pending):
                try:
                    if self.state(run_id) in TERMINAL_STATES:
                        pending.discard(run_id)
                except NotFound:
                    pending.discard(run_id)

        def stop(message) -> bool:
            if not runs or not until_terminal:
                return False
            if message is not None and message.get("kind") == "state" and \
                    message.get("status", {}).get("state") in TERMINAL_STATES:
                pending.discard(message.get("run"))
            elif message is None and time.monotonic() - last_check[0] > 2.0:
                # Messages published before the subscription took hold are not delivered:
                # ask REST now and then so that a terminal state missed that way ends it too.
                last_check[0] = time.monotonic()
                check_rest()
            return not pending

        yield from zmq_api.subscribe(self._context(), endpoints["data"], topics, kinds,
                                     idle_timeout, stop)

    def close(self) -> None:
        """Closes the ZeroMQ context (REST holds no connection between calls)."""
        if self._zmq_context is not None:
            self._zmq_context.destroy(0)
            self._zmq_context = None

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Watch:
    """The iterator :meth:`Client.watch` returns: events as dicts, see there.

    Attributes:
        run: the run id.
        last_event_id: the id of the last event received (what a reconnect resumes after).
        reconnects: how many times the stream was opened again after it dropped.
        state: the body of the last ``state`` event (``{"status", "control"}``), or None.
        terminal: whether a terminal state was seen.
    """

    def __init__(self, client: Client, run_id: str, kinds: Optional[Iterable[str]],
                 last_event_id: Optional[int], reconnect: bool, read_timeout: float,
                 give_up_after: float):
        self.client = client
        self.run = run_id
        self.kinds = None if kinds is None else frozenset(kinds)
        self.last_event_id = last_event_id
        self.reconnects = 0
        self.state: Optional[Dict[str, Any]] = None
        self.terminal = False
        self._reconnect = reconnect
        self._read_timeout = read_timeout
        self._give_up_after = give_up_after
        self._events = self._generate()

    def __iter__(self) -> "Watch":
        return self

    def __next__(self) -> Dict[str, Any]:
        return next(self._events)

    def close(self) -> None:
        """Stops following (closes the connection)."""
        self._events.close()

    def _event(self, frame: Dict[str, Any]) -> Optional[Dict[str, Any]]:
        kind = frame.get("event") or "message"
        try:
            data = json.loads(frame.get("data") or "null")
        except ValueError as e:
            raise ProtocolError(f"/events: an event whose data is not JSON ({e})") from None
        event_id = frame.get("id")
        event: Dict[str, Any] = {"kind": kind, "event_id": event_id}
        if isinstance(data, dict) and "header" in data and "body" in data:
            event["header"] = data["header"]
            if isinstance(data["body"], dict):
                event.update(data["body"])
        else:
            event["header"] = None
            if isinstance(data, dict):
                event.update(data)
        if kind == "state":
            self.state = data.get("body") if isinstance(data, dict) else None
            if (self.state or {}).get("status", {}).get("state") in TERMINAL_STATES:
                self.terminal = True
        return event

    def _generate(self) -> Iterator[Dict[str, Any]]:
        failing_since: Optional[float] = None
        last_try_after_terminal = False
        connected = False
        while True:
            try:
                conn, response = self.client._open_events(self.run, self.last_event_id,
                                                          self._read_timeout)
                connected = True
            except NotFound:
                if connected:
                    return  # deleted meanwhile
                raise
            except ConnectionFailed:
                if not self._reconnect or not connected:
                    raise  # a daemon never reached is not waited for
                failing_since = failing_since or time.monotonic()
                if time.monotonic() - failing_since > self._give_up_after:
                    raise
                time.sleep(min(2.0, 0.1 * 2 ** min(self.reconnects, 5)))
                self.reconnects += 1
                continue
            dropped = False
            try:
                for frame in _sse_frames(response):
                    failing_since = None
                    if frame.get("id") is not None:
                        self.last_event_id = frame["id"]
                    if "event" not in frame and "data" not in frame:
                        continue
                    event = self._event(frame)
                    if self.kinds is None or event["kind"] in self.kinds:
                        yield event
            except (OSError, http.client.HTTPException):
                dropped = True
            finally:
                conn.close()
            if self.terminal:
                return
            if not self._reconnect:
                if dropped:
                    raise ConnectionFailed(f"/v1/runs/{self.run}/events: the connection dropped")
                return
            if not dropped:
                # The daemon ended the stream without a terminal state: a slow reader let go
                # (reconnect and be replayed), a deleted run, or a terminal run whose state
                # event is no longer buffered (one more try, then stop).
                try:
                    state = self.client.state(self.run)
                except NotFound:
                    return
                if state in TERMINAL_STATES:
                    if last_try_after_terminal:
                        return
                    last_try_after_terminal = True
            self.reconnects += 1


def _sse_frames(response: http.client.HTTPResponse) -> Iterator[Dict[str, Any]]:
    """The events of a text/event-stream (WHATWG's parsing rules): dicts with ``event``,
    ``data`` and ``id`` (an int) as far as given; ``{}`` for a comment (a heartbeat)."""
    frame: Dict[str, Any] = {}
    data: List[str] = []
    while True:
        raw = response.readline()
        if not raw:
            return  # the end of the stream: a partial event is dropped, as the spec says
        line = raw.decode("utf-8", "replace").rstrip("\r\n")
        if line == "":
            if data:
                frame["data"] = "\n".join(data)
            if frame:
                yield frame
            frame, data = {}, []
            continue
        if line.startswith(":"):
            yield {}
            continue
        field, _, value = line.partition(":")
        if value.startswith(" "):
            value = value[1:]
        if field == "data":
            data.append(value)
        elif field == "event":
            frame["event"] = value
        elif field == "id":
            try:
                frame["id"] = int(value)
            except ValueError:
                pass


# ---------------------------------------------------------------------------------------------
# What fetch derives for a run that has not ended (as client/fetch.cc does)

_PROFILE_COLUMNS = [
    ("y", "d"), ("solid_fraction", ""), ("velocity_x", "d/T"), ("velocity_y", "d/T"),
    ("shear_rate", "1/T"), ("rotation", "1/T"), ("velocity_fluctuation", "d/T"),
    ("rotation_fluctuation", "1/T"), ("contact_xx", "m/T^2"), ("contact_xy", "m/T^2"),
    ("contact_yx", "m/T^2"), ("contact_yy", "m/T^2"), ("kinetic_xx", "m/T^2"),
    ("kinetic_xy", "m/T^2"), ("kinetic_yy", "m/T^2"), ("sigma_xx", "m/T^2"),
    ("sigma_yy", "m/T^2"), ("sigma_xy", "m/T^2"), ("pressure", "m/T^2"),
    ("shear_stress", "m/T^2"), ("inertial_number", ""), ("friction", ""),
]


def _profiles_csv(profile: Mapping[str, Any]) -> str:
    """profiles.csv's text from a profile/v1 body (cells as the daemon writes them: %.8g)."""
    lines = [",".join(f"{n}[{u}]" if u else n for n, u in _PROFILE_COLUMNS)]
    for i in range(len(profile.get("y", []))):
        cells = []
        for name, _ in _PROFILE_COLUMNS:
            column = profile.get(name, [])
            v = column[i] if i < len(column) else None
            cells.append("nan" if not isinstance(v, (int, float)) or v != v or
                         v in (float("inf"), float("-inf")) else "%.8g" % v)
        lines.append(",".join(cells))
    return "\n".join(lines) + "\n"


def _last_sample(series: str) -> Dict[str, Any]:
    out = {"height": None, "solid_fraction": None, "wall_pressure": None,
           "wall_shear_stress": None, "contacts": None}
    lines = [l for l in series.splitlines() if l.strip()]
    if len(lines) < 2:
        return out
    header = [h.split("[")[0] for h in lines[0].split(",")]
    row = dict(zip(header, lines[-1].split(",")))
    for key in ("height", "solid_fraction", "wall_pressure", "wall_shear_stress"):
        try:
            v = float(row.get(key, "nan"))
            out[key] = v if v == v and abs(v) != float("inf") else None
        except ValueError:
            pass
    try:
        out["contacts"] = int(row.get("contacts", ""))
    except ValueError:
        pass
    return out


def _derived_summary(run: Mapping[str, Any], series: str) -> Dict[str, Any]:
    """``shearcell/fetch-summary/v1``: what summary.json says, from the run resource."""
    status = run.get("status", {})
    state = status.get("state", "")
    outcome = {"SUCCEEDED": "completed", "FAILED": "failed",
               "CANCELLED": "cancelled"}.get(state, "running")
    steady = steady_condition(run)
    condition = (steady or {}).get("status", "Unknown")
    since = (steady or {}).get("since_strain")
    strain = status.get("strain") or 0
    summary = {
        "schema": "shearcell/fetch-summary/v1",
        "run": run.get("metadata", {}).get("id", ""),
        "state": state,
        "status": outcome,
        "scene": run.get("spec", {}).get("scene", {}),
        "control": run.get("spec", {}).get("control", {}),
        "steps": status.get("step"),
        "time": status.get("time"),
        "shear_strain": strain,
        "steps_per_second": status.get("steps_per_second"),
        "start_time": status.get("start_time"),
        "end_time": status.get("end_time"),
        "final": _last_sample(series),
        "steady_state": {
            "verdict": {"True": "steady", "False": "transient"}.get(condition, "unknown"),
            "steady_since": since,
            "steady_strain": strain - since if isinstance(since, (int, float)) else None,
            "reason": (steady or {}).get("reason"),
            "message": (steady or {}).get("message"),
        },
        "observables": status.get("observables"),
    }
    if "error" in status:
        summary["error"] = status["error"]
    return summary
