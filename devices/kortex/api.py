"""The part of Kinova's `kortex_api` the Kortex driver uses, imported only when a driver is built.

`kortex_api` is a wheel Kinova distributes with the Kortex SDK (github.com/Kinovarobotics/kortex, "Download links";
not on the package registries). The names below are those of Kinova's Python examples and API reference
(kortex/api_python/examples, api_python/doc/markdown): module paths, classes and protobuf messages. Tests install a
fake of exactly this surface into `sys.modules` (tests/drivers/fake_kortex.py).
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from devices.errors import DriverUnavailable

KORTEX_API_MISSING = (
    "the kortex driver needs Kinova's kortex_api Python package, which is not installed; Kinova distributes it "
    "outside the package registries: download the kortex_api wheel (kortex_api-2.x.y-py3-none-any.whl) from the "
    "Kortex releases (github.com/Kinovarobotics/kortex, 'Download links') and run pip install <that wheel>")
"""The one-line message when a scenario asks for the kortex driver and `kortex_api` is absent."""


@dataclass(frozen=True)
class KortexApi:
    """The classes and message modules of `kortex_api` that the driver uses."""

    TCPTransport: Any           # kortex_api.TCPTransport.TCPTransport: connect(ip, port), disconnect()
    UDPTransport: Any           # kortex_api.UDPTransport.UDPTransport
    RouterClient: Any           # kortex_api.RouterClient.RouterClient(transport, error_callback)
    RouterClientSendOptions: Any  # .timeout_ms, .andForget, .delay_ms
    SessionManager: Any         # kortex_api.SessionManager.SessionManager(router): CreateSession, CloseSession
    BaseClient: Any             # ...client_stubs.BaseClientRpc.BaseClient(router)
    BaseCyclicClient: Any       # ...client_stubs.BaseCyclicClientRpc.BaseCyclicClient(router)
    Session_pb2: Any            # ...messages.Session_pb2: CreateSessionInfo
    Base_pb2: Any               # ...messages.Base_pb2: ServoingModeInformation, LOW_LEVEL_SERVOING, ...
    BaseCyclic_pb2: Any         # ...messages.BaseCyclic_pb2: Command, Feedback
    errors: tuple               # KServerException, KClientException: what a failed call raises


_MODULES = {
    "TCPTransport": ("kortex_api.TCPTransport", "TCPTransport"),
    "UDPTransport": ("kortex_api.UDPTransport", "UDPTransport"),
    "RouterClient": ("kortex_api.RouterClient", "RouterClient"),
    "RouterClientSendOptions": ("kortex_api.RouterClient", "RouterClientSendOptions"),
    "SessionManager": ("kortex_api.SessionManager", "SessionManager"),
    "BaseClient": ("kortex_api.autogen.client_stubs.BaseClientRpc", "BaseClient"),
    "BaseCyclicClient": ("kortex_api.autogen.client_stubs.BaseCyclicClientRpc", "BaseCyclicClient"),
    "Session_pb2": ("kortex_api.autogen.messages.Session_pb2", None),
    "Base_pb2": ("kortex_api.autogen.messages.Base_pb2", None),
    "BaseCyclic_pb2": ("kortex_api.autogen.messages.BaseCyclic_pb2", None),
}
_ERRORS = (("kortex_api.Exceptions.KServerException", "KServerException"),
           ("kortex_api.Exceptions.KClientException", "KClientException"))


def load_kortex_api() -> KortexApi:
    """Import the `kortex_api` surface the driver uses.

    Raises:
        DriverUnavailable: `kortex_api` is not installed (the message says where to get it), or it lacks one of the
            names (an incompatible version; the message names it).
    """
    try:
        importlib.import_module("kortex_api")
    except ImportError:
        raise DriverUnavailable(KORTEX_API_MISSING) from None
    found = {}
    try:
        for key, (module, name) in _MODULES.items():
            mod = importlib.import_module(module)
            found[key] = mod if name is None else getattr(mod, name)
        errors = tuple(getattr(importlib.import_module(m), n) for m, n in _ERRORS)
    except (ImportError, AttributeError) as exc:
        raise DriverUnavailable(f"the installed kortex_api lacks what the kortex driver uses ({exc}); install "
                                "Kinova's kortex_api 2.x wheel") from None
    return KortexApi(errors=errors, **found)


__all__ = ["KORTEX_API_MISSING", "KortexApi", "load_kortex_api"]
