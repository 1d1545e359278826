"""shearcell_client: a Python client of the shearcell daemon (shearcelld) for scripts and
notebooks.

    from shearcell_client import Client
    c = Client("http://127.0.0.1:7600", token="...")
    run = c.submit("examples/standard.json", labels={"project": "demo"})
    for event in c.watch(run["metadata"]["id"], kinds=("obs",)):
        print(event["strain"], event["friction"])

REST and Server-Sent Events with the standard library; numpy for series, profiles and
snapshots; pyzmq (optional) for the ZeroMQ data and snapshot sockets. The contract is the
daemon's: proto/DAEMON.md, proto/openapi.json, proto/OUTPUTS.md (units).
"""

from .client import (EVENT_KINDS, TERMINAL_STATES, Client, Watch, label_selector, load_scene,
                     steady_condition)
from .errors import (Conflict, ConnectionFailed, Internal, InvalidArgument, NotFound,
                     PayloadTooLarge, PermissionDenied, PreconditionFailed, ProtocolError,
                     ShearcellError, Unauthenticated, Unavailable, UnsupportedVersion)

__version__ = "0.1.0"

__all__ = [
    "Client", "Watch", "TERMINAL_STATES", "EVENT_KINDS", "load_scene", "label_selector",
    "steady_condition", "ShearcellError", "InvalidArgument", "Unauthenticated",
    "PermissionDenied", "NotFound", "Conflict", "PreconditionFailed", "PayloadTooLarge",
    "UnsupportedVersion", "Unavailable", "Internal", "ConnectionFailed", "ProtocolError",
]


def __getattr__(name):  # Snapshot and Table without importing numpy up front
    if name == "Snapshot":
        from .snapshot import Snapshot
        return Snapshot
    if name == "Table":
        from .tables import Table
        return Table
    raise AttributeError(name)
