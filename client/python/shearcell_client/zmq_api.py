"""The daemon's ZeroMQ side, for what REST does not offer (proto/DAEMON.md "ZeroMQ"):

- :func:`subscribe`: the data socket (PUB) followed for many runs at once, or every run
  (topic prefix ``r/``); REST's ``/events`` follows one run per connection.
- :func:`get_snapshot`: ``get_snapshot/v1`` on the snapshot socket: the grains as raw
  little-endian float64 frames, with the step, the simulated time, the cell length and the
  height (REST's binary snapshot carries the step alone).

Needs pyzmq (Debian python3-zmq); the rest of the client does not. Without CURVE only (a
daemon beyond loopback with CURVE needs the sockets' ``curve_*`` options, not set here).
"""

from __future__ import annotations

import itertools
import json
import time
from datetime import datetime, timezone
from typing import Any, Dict, Iterator, List, Optional, Sequence, Tuple

import zmq

from .errors import ConnectionFailed, ProtocolError, error_from_problem

PROTOCOL = "shearcell/1.0"
_seq = itertools.count(1)


def _now() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


def header(message_type: str, run: Optional[str] = None) -> Dict[str, Any]:
    """A request envelope (messages/envelope.schema.json)."""
    return {"protocol": PROTOCOL, "type": message_type, "run": run, "seq": next(_seq),
            "generation": None, "step": None, "sim_time": None, "wall_time": _now()}


class RequestSocket:
    """A DEALER on the control or snapshot socket that said ``hello/v1`` (with the token)."""

    def __init__(self, context: zmq.Context, endpoint: str, token: Optional[str],
                 timeout: float = 30.0, client: str = "shearcell-python"):
        self.endpoint = endpoint
        self.timeout = timeout
        self.socket = context.socket(zmq.DEALER)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.connect(endpoint)
        self.hello = self.request("hello/v1", None,
                                  {"client": client, "protocols": [PROTOCOL], "token": token})

    def request(self, message_type: str, run: Optional[str], body: Dict[str, Any]
                ) -> Tuple[Dict[str, Any], Dict[str, Any], List[bytes]]:
        """Sends one request; its reply's header, body and further (binary) frames. An
        ``error/v1`` reply is raised as the matching :class:`ShearcellError`."""
        self.socket.send_multipart([json.dumps(header(message_type, run)).encode(),
                                    json.dumps(body).encode()])
        if not self.socket.poll(int(self.timeout * 1000)):
            raise ConnectionFailed(f"no reply to {message_type} from {self.endpoint} within "
                                   f"{self.timeout:g} s")
        frames = self.socket.recv_multipart()
        while frames and frames[0] == b"":  # a REQ-style delimiter, if any
            frames = frames[1:]
        if len(frames) < 2:
            raise ProtocolError(f"{message_type}: a reply of {len(frames)} frames")
        try:
            reply_header, reply_body = json.loads(frames[0]), json.loads(frames[1])
        except ValueError as e:
            raise ProtocolError(f"{message_type}: a reply that is not JSON ({e})") from None
        if reply_header.get("type") == "error/v1":
            raise error_from_problem(reply_body)
        return reply_header, reply_body, frames[2:]

    def close(self) -> None:
        self.socket.close(0)


def get_snapshot(context: zmq.Context, endpoint: str, token: Optional[str], run: str,
                 timeout: float = 30.0) -> Tuple[Dict[str, Any], Dict[str, Any], List[bytes]]:
    """``get_snapshot/v1`` on the snapshot socket: header, body and the six column frames."""
    sock = RequestSocket(context, endpoint, token, timeout)
    try:
        return sock.request("get_snapshot/v1", run, {})
    finally:
        sock.close()


def subscribe(context: zmq.Context, endpoint: str, topics: Sequence[str],
              kinds: Optional[Sequence[str]] = None, idle_timeout: Optional[float] = None,
              stop=None, poll_seconds: float = 0.25) -> Iterator[Dict[str, Any]]:
    """Published messages of ``topics`` (prefixes such as ``r/<run>/`` or ``r/``) as dicts
    ``{"kind", "topic", "run", "seq", "header", **body}``, ``kind`` the type without
    ``/v1`` (``obs``, ``state``, ``control``, ``profile``, ``log``, ``heartbeat``).

    Ends when ``stop(message)`` returns true (called for every message, and with None about
    every ``poll_seconds`` while nothing arrives), or after ``idle_timeout`` seconds without
    a message. A gap in a topic's ``seq`` (a slow subscriber's dropped messages) is reported
    as ``{"kind": "gap", "topic", "expected", "seq"}`` before the message after it."""
    sub = context.socket(zmq.SUB)
    sub.setsockopt(zmq.LINGER, 0)
    for topic in topics:
        sub.setsockopt(zmq.SUBSCRIBE, topic.encode())
    sub.connect(endpoint)
    last_seq: Dict[str, int] = {}
    last_message = time.monotonic()
    try:
        while True:
            if not sub.poll(int(poll_seconds * 1000)):
                if stop is not None and stop(None):
                    return
                if idle_timeout is not None and time.monotonic() - last_message > idle_timeout:
                    return
                continue
            frames = sub.recv_multipart()
            last_message = time.monotonic()
            if len(frames) != 3:
                raise ProtocolError(f"a published message of {len(frames)} frames")
            topic = frames[0].decode("ascii", "replace")
            head, body = json.loads(frames[1]), json.loads(frames[2])
            kind = str(head.get("type", "")).split("/")[0]
            seq = head.get("seq")
            if isinstance(seq, int):
                expected = last_seq.get(topic, seq - 1) + 1
                last_seq[topic] = seq
                if seq != expected:
                    yield {"kind": "gap", "topic": topic, "expected": expected, "seq": seq}
            message = {"kind": kind, "topic": topic, "run": head.get("run"), "seq": seq,
                       "header": head}
            if isinstance(body, dict):
                message.update(body)
            if kinds is None or kind in kinds:
                yield message
            if stop is not None and stop(message):
                return
    finally:
        sub.close(0)
