"""`varstudy serve`: a live web view over the results database, read-only.

The view reads through one read-only `Store` (as `varstudy status` and `report` do), so it never
writes and never holds a lock a running `submit` waits for: SQLite is opened mode=ro in WAL, where
readers and the one writer do not block each other; PostgreSQL sessions are read-only. The numbers
are the CLI's: progress from `scheduler.status`, tables from `report.registry`.

Safety: it binds 127.0.0.1 unless told otherwise, and any other address needs a token (`--token`
or $VARSTUDY_SERVE_TOKEN), or it refuses to start. Starlette, uvicorn, Jinja2 and Plotly are
imported only here (`varstudy --help` and the read commands stay quick).
"""

from __future__ import annotations

import ipaddress
import socket

TOKEN_ENV = "VARSTUDY_SERVE_TOKEN"
MIN_TOKEN_CHARS = 16


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def host_problem(host: str, token: str | None, port: int) -> str | None:
    """Why the view may not start with these settings (None: it may)."""
    if not 1 <= port <= 65535:
        return f"--port {port}: expected a port in 1..65535"
    if token is not None and len(token) < MIN_TOKEN_CHARS:
        return f"--token: expected at least {MIN_TOKEN_CHARS} characters (e.g. python -c 'import secrets; " \
               "print(secrets.token_urlsafe())')"
    if not is_loopback(host) and not token:
        return (f"--host {host} would let other machines read the database; give a token with --token or "
                f"${TOKEN_ENV} (or serve on 127.0.0.1 and reach it through ssh -L)")
    return None


def bind(host: str, port: int) -> socket.socket:
    """The listening socket (an address in use is an OSError the CLI reports in one line)."""
    family = socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host.strip("[]"), port))
    except OSError:
        sock.close()
        raise
    sock.listen(128)
    sock.set_inheritable(True)
    return sock


def serve(url: str | None, host: str, port: int, token: str | None) -> None:
    """Open the database read-only and answer on host:port until Ctrl-C."""
    import uvicorn

    from varstudy.serve.app import create_app
    from varstudy.store import Store

    Store.open(url, create=False, read_only=True).close()  # a missing or old database: one line, now
    sock = bind(host, port)
    try:
        app = create_app(lambda: Store.open(url, create=False, read_only=True), token=token,
                         loopback=is_loopback(host))
    except BaseException:
        sock.close()
        raise
    store = app.state.site.store
    try:
        shown = f"[{host.strip('[]')}]" if ":" in host else host
        address = f"http://{shown}:{sock.getsockname()[1]}/" + (f"?token={token}" if token else "")
        print(f"varstudy serve: {address} over {store.url} (read-only; Ctrl-C stops)", flush=True)
        config = uvicorn.Config(app, log_level="warning", access_log=False, lifespan="off")
        uvicorn.Server(config).run(sockets=[sock])
    finally:
        sock.close()
        app.state.site.close()
