"""The ASGI application of `varstudy serve`: pages, their live fragments, and the files they load.

Pages: `/` (the studies), `/study/S` (a study), `/study/S/run/R` (a run). Each page is rendered
whole on the server and names, in data attributes, the fragments and JSON it re-fetches every
`POLL_MS` (static/live.js): what a submit changes appears without a reload. Every script and style
comes from varstudy itself (static/, and Plotly's own bundle from the plotly package): no CDN.

Errors: a study or run the database does not hold is a 404 page of one line; a database that
refuses is a 503 of one line; anything else a 500 of one line naming the exception. No page ever
carries a traceback. A token, when set, is asked of every request (`?token=`, then a cookie;
or an `Authorization: Bearer` header); bound to loopback, only loopback Host headers are served
(a DNS-rebinding page cannot read the view).
"""

from __future__ import annotations

import asyncio
import hmac
import json
import logging
from collections.abc import Awaitable, Callable
from concurrent.futures import ThreadPoolExecutor
from importlib import resources
from pathlib import Path
from typing import Any

from jinja2 import Environment, PackageLoader, select_autoescape
from starlette.applications import Starlette
from starlette.exceptions import HTTPException
from starlette.middleware import Middleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.requests import Request
from starlette.responses import FileResponse, HTMLResponse, JSONResponse, PlainTextResponse, Response
from starlette.routing import Route
from starlette.types import ASGIApp, Receive, Scope, Send

from varstudy.analysis.frames import AnalysisError
from varstudy.output import Grid, render
from varstudy.report.registry import REPORTS
from varstudy.report.study import Unsupported
from varstudy.serve import fragments, reads, views
from varstudy.store import Store, StoreError

POLL_MS = 3000  # the pages re-fetch their live parts this often (the issue asks for at most 5 s)
LOOPBACK_HOSTS = ["127.0.0.1", "localhost", "::1", "[::1]"]
TOKEN_COOKIE = "varstudy_token"
TEXT_FORMATS = {"json": "application/json", "csv": "text/csv", "markdown": "text/markdown",
                "latex": "text/x-latex"}
STATIC = Path(str(resources.files("varstudy.serve") / "static"))
log = logging.getLogger("varstudy.serve")


def plotly_js() -> Path:
    """Plotly's JavaScript bundle as the plotly package ships it."""
    return Path(str(resources.files("plotly") / "package_data" / "plotly.min.js"))


class Site:
    """What every handler shares: the read-only store, the cached views, the templates."""

    def __init__(self, open_store: Callable[[], Store]) -> None:
        # two threads, each with a store of its own (an SQLite connection belongs to its thread):
        # pages read on `reader`; the slow views (views.Cache.latest) build on `builder`
        self.reader = ThreadPoolExecutor(max_workers=1, thread_name_prefix="varstudy-serve-db")
        self.builder = ThreadPoolExecutor(max_workers=1, thread_name_prefix="varstudy-serve-build")
        self.store = self.reader.submit(open_store).result()
        self.builder_store = self.builder.submit(open_store).result()
        self.cache = views.Cache()
        self.templates = Environment(loader=PackageLoader("varstudy.serve", "templates"),
                                     autoescape=select_autoescape(["html"]))
        for name in self.templates.list_templates():  # compiled now, not on the first page asked for
            self.templates.get_template(name)

    def close(self) -> None:
        """Close each store on the thread whose connections it holds (SQLite's rule), then the threads."""
        self.builder.submit(self.builder_store.close).result()
        self.builder.shutdown()
        self.reader.submit(self.store.close).result()
        self.reader.shutdown()

    def latest(self, view: str, study: str, build: Callable[[Store], Any]) -> tuple[Any, bool]:
        return self.cache.latest(self.store, view, study, build, self.builder, self.builder_store)

    def page(self, request: Request, template: str, status: int = 200, **values: Any) -> HTMLResponse:
        root = str(request.scope.get("root_path", "")) + "/"
        context = {"root": root, "database": self.store.url, "poll_ms": POLL_MS,
                   "page": template.removesuffix(".html"), "plots": False, "title": "", **values}
        text = self.templates.get_template(template).render(**context)
        return HTMLResponse(text, status_code=status)


def one_line(error: BaseException) -> str:
    lines = [line.strip() for line in str(error).strip().splitlines() if line.strip()]
    return "; ".join(lines) or type(error).__name__


Handler = Callable[[Site, Request], Response]


def answers(kind: str, handler: Handler) -> Callable[[Request], Awaitable[Response]]:
    """`handler` with every error turned into one line: an HTML page (`kind` "page"), an HTML piece
    ("fragment") or JSON ("json"). It runs on the site's one database thread: a read-only SQLite
    connection belongs to the thread that opened it, and one reader at a time is all a running
    submit ever shares its database with."""
    async def endpoint(request: Request) -> Response:
        site: Site = request.app.state.site
        return await asyncio.get_running_loop().run_in_executor(site.reader, _answer, kind, handler, site,
                                                                request)
    return endpoint


def _answer(kind: str, handler: Handler, site: Site, request: Request) -> Response:
    try:
        return handler(site, request)
    except reads.NotFound as error:
        status, message = 404, one_line(error)
    except (Unsupported, AnalysisError) as error:
        status, message = 404, one_line(error)
    except StoreError as error:
        status, message = 503, f"the database refused: {one_line(error)}"
    except Exception as error:  # noqa: BLE001 - a bug: one line on the page, the traceback in the log
        log.exception("varstudy serve: %s failed", request.url.path)
        status, message = 500, f"internal error: {type(error).__name__}: {one_line(error)}"
    return error_response(site, request, kind, status, message)


def error_response(site: Site, request: Request, kind: str, status: int, message: str) -> Response:
    if kind == "json":
        return JSONResponse({"error": message}, status_code=status)
    if kind == "fragment":
        return HTMLResponse(f'<p class="error">{_escape(message)}</p>', status_code=status)
    return site.page(request, "error.html", status=status, message=message, title="error")


def _escape(text: str) -> str:
    import html

    return html.escape(text)


def _study(request: Request) -> str:
    return reads.known_study(request.app.state.site.store, request.path_params["study"])


# --- pages ---

def studies_page(site: Site, request: Request) -> Response:
    return site.page(request, "studies.html", title="studies", fragment=_studies(site, request))


def _studies(site: Site, request: Request) -> str:
    return fragments.studies_table(reads.studies(site.store), str(request.scope.get("root_path", "")) + "/")


def study_page(site: Site, request: Request) -> Response:
    study = _study(request)
    root = str(request.scope.get("root_path", "")) + "/"
    return site.page(request, "study.html", title=study, study=study, plots=True,
                     base=fragments.study_url(root, study),
                     progress=fragments.progress(reads.progress(site.store, study)))


def run_page(site: Site, request: Request) -> Response:
    study = _study(request)
    run_id = request.path_params["run_id"]
    view = reads.run_view(site.store, study, run_id)
    root = str(request.scope.get("root_path", "")) + "/"
    return site.page(request, "run.html", title=run_id, study=study, run_id=run_id, plots=True,
                     study_url=fragments.study_url(root, study), base=fragments.run_url(root, study, run_id),
                     fragment=fragments.run_state(view), config=json.dumps(view["config"], indent=2))


# --- live fragments and data ---

def studies_fragment(site: Site, request: Request) -> Response:
    return HTMLResponse(_studies(site, request))


def progress_fragment(site: Site, request: Request) -> Response:
    return HTMLResponse(fragments.progress(reads.progress(site.store, _study(request))))


def tables_fragment(site: Site, request: Request) -> Response:
    study = _study(request)
    items, current = site.latest("tables", study, lambda store: views.table_grids(store, study))
    root = str(request.scope.get("root_path", "")) + "/"
    if items is None:
        shown = ""
    elif isinstance(items, str):  # the build failed: its one line
        shown = fragments.one_grid("tables", items)
    else:
        shown = fragments.grids(items, study, root)
    return HTMLResponse(fragments.pending("the paper's tables", shown, current))


def outliers_fragment(site: Site, request: Request) -> Response:
    study = _study(request)
    grid, current = site.latest("outliers", study, lambda store: views.outliers(store, study))
    shown = "" if grid is None else fragments.one_grid("outliers", grid)
    return HTMLResponse(fragments.pending("outliers", shown, current))


def troubles_fragment(site: Site, request: Request) -> Response:
    study = _study(request)
    root = str(request.scope.get("root_path", "")) + "/"
    return HTMLResponse(fragments.troubles(reads.troubled_runs(site.store, study), study, root))


def runs_fragment(site: Site, request: Request) -> Response:
    study = _study(request)
    root = str(request.scope.get("root_path", "")) + "/"
    return HTMLResponse(fragments.runs(site.store.load_runs(study), study, root))


def curves_json(site: Site, request: Request) -> Response:
    study = _study(request)
    curves, current = site.latest("curves", study, lambda store: views.curves(store, study))
    if isinstance(curves, views.Failed):
        raise RuntimeError(str(curves))
    return JSONResponse({**(curves or {"tasks": []}), "pending": not current})


def table_text(site: Site, request: Request) -> Response:
    study = _study(request)
    table, fmt = request.path_params["table"], request.path_params["fmt"]
    if table not in REPORTS or REPORTS[table].kind != "table":
        raise reads.NotFound(f"no table named {table!r}; expected one of: "
                             f"{', '.join(n for n, r in REPORTS.items() if r.kind == 'table')}")
    if fmt not in TEXT_FORMATS:
        raise reads.NotFound(f"no format {fmt!r}; expected one of: {', '.join(TEXT_FORMATS)}")
    items, current = site.latest("tables", study, lambda store: views.table_grids(store, study))
    built = dict(items) if current and isinstance(items, list) else {}
    if isinstance(built.get(table), Grid):  # the page's own table, built already: the same grid
        text = render(built[table], fmt)
    else:
        text = site.cache.get(site.store, f"table {table} {fmt}", study,
                              lambda: views.table_text(site.store, study, table, fmt))
    return PlainTextResponse(text, media_type=TEXT_FORMATS[fmt])


def run_fragment(site: Site, request: Request) -> Response:
    view = reads.run_view(site.store, _study(request), request.path_params["run_id"])
    return HTMLResponse(fragments.run_state(view))


def run_json(site: Site, request: Request) -> Response:
    view = reads.run_view(site.store, _study(request), request.path_params["run_id"])
    return JSONResponse({"run": view["run"], "curve": view["curve"], "traces": view["traces"]})


def no_icon(site: Site, request: Request) -> Response:
    return Response(status_code=204)  # the browser's unasked-for request: no file, no error line


def static_file(site: Site, request: Request) -> Response:
    name = request.path_params["name"]
    files = {"style.css": STATIC / "style.css", "live.js": STATIC / "live.js", "plotly.min.js": plotly_js()}
    if name not in files:
        raise reads.NotFound(f"no file {name!r}")
    return FileResponse(files[name], headers={"Cache-Control": "max-age=3600"})


ROUTES = [
    ("/", studies_page, "page"),
    ("/fragment/studies", studies_fragment, "fragment"),
    ("/study/{study}", study_page, "page"),
    ("/study/{study}/fragment/progress", progress_fragment, "fragment"),
    ("/study/{study}/fragment/tables", tables_fragment, "fragment"),
    ("/study/{study}/fragment/outliers", outliers_fragment, "fragment"),
    ("/study/{study}/fragment/troubles", troubles_fragment, "fragment"),
    ("/study/{study}/fragment/runs", runs_fragment, "fragment"),
    ("/study/{study}/curves.json", curves_json, "json"),
    ("/study/{study}/table/{table}.{fmt}", table_text, "json"),
    ("/study/{study}/run/{run_id}", run_page, "page"),
    ("/study/{study}/run/{run_id}/fragment", run_fragment, "fragment"),
    ("/study/{study}/run/{run_id}/run.json", run_json, "json"),
    ("/static/{name}", static_file, "page"),
    ("/favicon.ico", no_icon, "page"),
]


class TokenGate:
    """Every request must carry the token: `?token=` (answered with a cookie, so the page's own
    requests carry it), the cookie, or `Authorization: Bearer TOKEN`; else one line, 401."""

    def __init__(self, app: ASGIApp, token: str) -> None:
        self.app, self.token = app, token

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        request = Request(scope)
        given = request.query_params.get("token")
        header = request.headers.get("authorization", "")
        offered = [given, request.cookies.get(TOKEN_COOKIE),
                   header.removeprefix("Bearer ") if header.startswith("Bearer ") else None]
        if not any(value is not None and hmac.compare_digest(value.encode(), self.token.encode())
                   for value in offered):
            response: Response = PlainTextResponse(
                "varstudy serve: this view needs its token (open the URL it printed, with ?token=...)\n",
                status_code=401)
            await response(scope, receive, send)
            return
        if given is not None:
            await self.app(scope, receive, _with_cookie(send, self.token))
            return
        await self.app(scope, receive, send)


def _with_cookie(send: Send, token: str) -> Send:
    async def sending(message: dict[str, Any]) -> None:
        if message["type"] == "http.response.start":
            cookie = f"{TOKEN_COOKIE}={token}; HttpOnly; SameSite=Strict; Path=/".encode()
            message = {**message, "headers": [*message.get("headers", []), (b"set-cookie", cookie)]}
        await send(message)
    return sending  # type: ignore[return-value]


async def _http_error(request: Request, error: Exception) -> Response:
    """Starlette's own errors (an unknown path, a method not allowed) as the one-line page."""
    assert isinstance(error, HTTPException)
    message = "no such page" if error.status_code == 404 else str(error.detail)
    return error_response(request.app.state.site, request, "page", error.status_code, message)


def create_app(open_store: Callable[[], Store], *, token: str | None = None, loopback: bool = True
               ) -> Starlette:
    """The application over the read-only stores `open_store` opens (closed by `app.state.site.close()`)."""
    middleware = []
    if loopback:
        middleware.append(Middleware(TrustedHostMiddleware, allowed_hosts=LOOPBACK_HOSTS))
    if token:
        middleware.append(Middleware(TokenGate, token=token))
    routes = [Route(path, answers(kind, handler), methods=["GET", "HEAD"]) for path, handler, kind in ROUTES]
    app = Starlette(routes=routes, middleware=middleware,
                    exception_handlers={HTTPException: _http_error})
    app.state.site = Site(open_store)
    return app

