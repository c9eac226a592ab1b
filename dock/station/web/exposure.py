"""Where the dock's web view may listen, and the URL it prints (no aiohttp here: the command line checks an
address before it imports the server).

The view shows patients' sessions, so it listens on loopback unless given a token of at least
:data:`MIN_TOKEN` characters, which every request must then carry (:mod:`dock.station.web.app`).
"""

from __future__ import annotations

import ipaddress
import re

#: the shortest token accepted
MIN_TOKEN = 16
#: a token's characters: RFC 6750's b64token, what ``Authorization: Bearer`` can carry (a header's blanks are
#: stripped, so a token with them could only be given in the query)
_B64TOKEN = re.compile(r"^[A-Za-z0-9._~+/=-]+$")


class WebError(ValueError):
    """A view that must not be served as asked (an exposed address without a token, a weak token): one line."""


def is_loopback(host: str) -> bool:
    """``localhost`` or a loopback IP literal (127.0.0.0/8, ::1)."""
    if host.lower().rstrip(".") == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def host_name(header: str) -> str | None:
    """The name in a ``Host`` header (``name``, ``name:port``, ``[v6]:port``), or None when it is no such thing
    (a port out of range, an unclosed bracket): read here, not through a URL parser that raises on them."""
    if header.startswith("["):
        name, sep, rest = header[1:].partition("]")
        port = rest[1:] if rest.startswith(":") else None
        if not sep or (rest and port is None):
            return None
    else:
        name, _, port = header.partition(":") if header.count(":") == 1 else (header, "", None)
    if port is not None and port != "" and not (port.isdigit() and port.isascii() and int(port) <= 65535):
        return None
    return name


def check_exposure(host: str, token: str | None) -> None:
    """Refuse (:class:`WebError`) a non-loopback ``host`` without a token, and a token that is too short."""
    if token is not None and len(token) < MIN_TOKEN:
        raise WebError(f"--http-token is {len(token)} characters; give at least {MIN_TOKEN} (e.g. python -c "
                       "'import secrets; print(secrets.token_urlsafe(24))')")
    if token is not None and not _B64TOKEN.match(token):
        raise WebError("--http-token must be of A-Z a-z 0-9 - . _ ~ + / = only (what an 'Authorization: Bearer' "
                       "header carries: no blanks, no other characters), e.g. python -c 'import secrets; "
                       "print(secrets.token_urlsafe(24))'")
    if token is None and not is_loopback(host):
        raise WebError(f"refusing to serve the dock view on {host!r}, which is not a loopback address: it shows "
                       "patients' sessions; use 127.0.0.1, or give --http-token TOKEN so that every request "
                       "must carry it")


def view_url(host: str, port: int) -> str:
    return f"http://{f'[{host}]' if ':' in host else host}:{port}/"
