"""``--scheduler`` addresses and the connection timeout, checked before any work (pure functions).

An address is ``local:N`` (a LocalCluster of N processes) or a Dask scheduler's
``PROTOCOL://HOST:PORT`` (``HOST:PORT`` means ``tcp://``). Anything else (``banana``, ``local2``,
``local:²``, a missing port) is a usage error at once, instead of the two minutes Dask spends
trying to make sense of it. Connecting to a valid but unreachable address gives up after
:func:`connect_timeout` seconds (``$MHR_SCHEDULER_TIMEOUT``, 10 by default).
"""
from __future__ import annotations

import ipaddress
import os
import re

from mhr_cli.errors import short_value

PROTOCOLS = ("tcp", "tls", "ws", "wss", "ucx")
MAX_LOCAL_WORKERS = 1024
DEFAULT_TIMEOUT = 10.0
MAX_TIMEOUT = 3600.0
TIMEOUT_VARIABLE = "MHR_SCHEDULER_TIMEOUT"

_LABEL = re.compile(r"^(?!-)[A-Za-z0-9-]{1,63}(?<!-)$")
_LOCALISH = re.compile(r"local\d*")       # local, local2: a local cluster meant, mistyped
_FORM = "tcp://HOST:PORT (a Dask scheduler) or local:N (N local processes)"


def _check_host(host: str, shown: str) -> str:
    if host.startswith("[") and host.endswith("]"):
        try:
            ipaddress.IPv6Address(host[1:-1])
        except ValueError:
            raise ValueError(f"{shown}: {short_value(host, 60)} is not an IPv6 address") from None
        return host
    if not host or len(host) > 253 or not all(_LABEL.match(part) for part in host.rstrip(".").split(".")):
        raise ValueError(f"{shown}: {short_value(host, 60)} is not a host name or IP address (expected {_FORM})")
    if re.fullmatch(r"[0-9.]+", host):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise ValueError(f"{shown}: {short_value(host, 60)} is not an IPv4 address") from None
    return host


def parse_scheduler(text: str) -> str:
    """The canonical form of a ``--scheduler`` address (``local:N``, ``PROTOCOL://HOST:PORT``), or
    ``ValueError`` with a message saying what is wrong; never touches the network."""
    if not isinstance(text, str):
        raise ValueError(f"{short_value(text)}: an address is text (expected {_FORM})")
    shown = short_value(text)
    value = text.strip()
    if not value:
        raise ValueError(f"{shown}: an empty address (expected {_FORM})")
    if not value.isascii() or any(c.isspace() or not c.isprintable() for c in value):
        raise ValueError(f"{shown}: only printable ASCII without spaces (expected {_FORM})")
    lower = value.lower()
    if lower.startswith("local:") or _LOCALISH.fullmatch(lower):   # not localhost:8786, a host
        digits = value[6:]
        if not lower.startswith("local:"):
            raise ValueError(f"{shown}: a local cluster is local:N (e.g. local:2)")
        if not digits.isdigit() or len(digits) > 4 or not 1 <= int(digits) <= MAX_LOCAL_WORKERS:
            raise ValueError(f"{shown}: local:N needs a worker count N from 1 to {MAX_LOCAL_WORKERS}")
        return f"local:{int(digits)}"
    protocol, sep, rest = value.partition("://")
    if not sep:
        protocol, rest = "tcp", value
    protocol = protocol.lower()
    if protocol not in PROTOCOLS:
        raise ValueError(f"{shown}: unknown protocol {short_value(protocol + '://', 30)} (one of "
                         f"{', '.join(PROTOCOLS)})")
    rest = rest.rstrip("/")
    host, colon, port = rest.rpartition(":")
    if not colon or (host.startswith("[") is not host.endswith("]")):
        raise ValueError(f"{shown}: no port (expected {_FORM})")
    if not port.isdigit() or len(port) > 5 or not 1 <= int(port) <= 65535:
        raise ValueError(f"{shown}: the port {short_value(port, 20)} is not a number from 1 to 65535")
    return f"{protocol}://{_check_host(host, shown)}:{int(port)}"


def parse_timeout(text: str | None) -> float:
    """Seconds to wait for a scheduler (``$MHR_SCHEDULER_TIMEOUT``): a number in (0, 3600]; ``None``
    or empty gives the default; anything else raises ``ValueError``."""
    if text is None or not text.strip():
        return DEFAULT_TIMEOUT
    try:
        seconds = float(text)
    except ValueError:
        raise ValueError(f"{TIMEOUT_VARIABLE}={short_value(text)} is not a number of seconds") from None
    if not 0 < seconds <= MAX_TIMEOUT:   # also NaN and inf
        raise ValueError(f"{TIMEOUT_VARIABLE}={short_value(text)}: give seconds in (0, {MAX_TIMEOUT:g}]")
    return seconds


def connect_timeout() -> float:
    """The connection timeout in seconds from ``$MHR_SCHEDULER_TIMEOUT``; ``ValueError`` when it is
    set to anything but a number of seconds in (0, 3600]."""
    return parse_timeout(os.environ.get(TIMEOUT_VARIABLE))


def check_scheduler(text: str, name: str = "--scheduler", timeout: float | None = None) -> tuple[str, float]:
    """The canonical address of a ``--scheduler`` (``name``: how the user gave it, e.g.
    ``$MHR_SCHEDULER``) and the seconds to wait for it (``timeout``, else from the environment);
    ``ValueError`` with the one-line message of a usage error. The one check of the command line
    and the library."""
    try:
        address = parse_scheduler(text)
    except ValueError as e:
        raise ValueError(f"{name} {e}") from None
    return address, connect_timeout() if timeout is None else parse_timeout(repr(float(timeout)))
