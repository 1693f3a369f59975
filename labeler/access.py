"""Who may open the app: the WebSocket's Origin and Host checked on every connection,
and the per-launch access token asked for in the page on a non-loopback bind
(:class:`labeler.app.LabelerApp` holds the token and the refusals)."""

from __future__ import annotations

import asyncio
import secrets
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .app import LabelerApp

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")


def connection_refusal(
    headers, *, host: str, port: int, token: str | None = None, path: str = "/"
) -> str | None:
    """Why a WebSocket handshake must be refused, or None to accept it.

    A browser always sends the ``Origin`` of the page that opens a socket, and a page
    cannot forge it: a foreign page (``http://evil.example``, another local port)
    that tries to drive the app is refused, as is a page reached under another host
    name (DNS rebinding: the ``Host`` header names the attacker's domain).  On a
    loopback bind the app's own origins are ``http://127.0.0.1:PORT``,
    ``http://localhost:PORT`` and ``http://[::1]:PORT``; a client that sends no
    Origin is a local program, not a web page, and is let in.  On any other bind
    the Origin must match the Host the browser asked for; the per-launch token is
    then asked for in the page (:class:`LabelerApp`)."""
    origin = headers.get("Origin")
    req_host = headers.get("Host") or ""
    if host in LOOPBACK_HOSTS:
        own = {f"{h}:{port}" for h in ("127.0.0.1", "localhost", "[::1]")}
        if req_host not in own:
            return f"Host {req_host!r} is not this app's ({sorted(own)})"
        if origin is not None and origin not in {f"http://{h}" for h in own}:
            return f"Origin {origin!r} is a foreign page"
        return None
    if origin is None:
        return "no Origin: on a non-loopback bind only the app's own page may connect"
    if origin != f"http://{req_host}":
        return f"Origin {origin!r} is a foreign page (Host {req_host!r})"
    return None


def handshake_headers(app: LabelerApp, client):
    """The HTTP headers of a client's WebSocket handshake (viser keeps the connection
    object; it has no public accessor for them)."""
    conns = getattr(app.server._websock_server, "_live_connections", None)
    conn = None if conns is None else conns.get(client.client_id)
    request = getattr(conn, "request", None)
    return None if request is None else request.headers


def close_connection(app: LabelerApp, client, why: str) -> None:
    """Refuse ``client``: say why (``app.refused``, stderr) and close its socket."""
    app.refused.append(why)
    print(f"gauge app: refused a connection: {why}", file=sys.stderr, flush=True)
    ws_server = app.server._websock_server
    conn = getattr(ws_server, "_live_connections", {}).get(client.client_id)
    loop = getattr(ws_server, "_background_event_loop", None)
    if conn is not None and loop is not None:
        asyncio.run_coroutine_threadsafe(conn.close(1008, "refused"), loop)


def gate_connection(app: LabelerApp, client) -> None:
    """A new tab: refused by :func:`connection_refusal`, else asked for the token where
    the launch has one, else its session starts."""
    headers = handshake_headers(app, client)
    if headers is None:  # fail closed if viser stops keeping the handshake
        close_connection(app, client, "the handshake's headers are not available: cannot check the Origin")
        return
    why = connection_refusal(headers, host=app.host, port=app.port)
    if why is not None:
        close_connection(app, client, why)
        return
    if app.token is None:
        app._start_session(client)
    else:
        ask_token(app, client)


def ask_token(app: LabelerApp, client) -> None:
    """A modal asking for the launch's token; nothing else is shown until it is right,
    and five wrong tries close the tab."""
    tries = [0]
    with client.gui.add_modal("Access token") as modal:
        client.gui.add_markdown("This app has **no login**. Enter the access token that `gauge app` printed.")
        field = client.gui.add_text("Token", initial_value="")
        go = client.gui.add_button("Open")

    def check(_event) -> None:
        if secrets.compare_digest(str(field.value).strip(), app.token or ""):
            modal.close()
            app._start_session(client)
            return
        tries[0] += 1
        if tries[0] >= 5:
            close_connection(app, client, "wrong access token five times")
        else:
            client.add_notification("Wrong token", "Try again.", auto_close_seconds=3.0)

    go.on_click(check)
