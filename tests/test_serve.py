"""`varstudy serve` over plain HTTP: a real server process on a real database (SQLite file; one
PostgreSQL check), each page's content, the CLI's numbers, the loopback default, the token, and
hostile paths. The browser test (a real Chromium beside a running submit) is test_serve_browser.py."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import quote

import psutil
import pytest
from typer.testing import CliRunner

from tests.scheduler_support import free_port, varstudy_process
from tests.serve_study import HALF, STUDY, populate
from varstudy.cli import app

# one worker runs the module: its `served` fixture (a study and a server) is made once
pytestmark = pytest.mark.xdist_group("serve")

TOKEN = "t0ken-for-the-test-0123456789"


class Served:
    def __init__(self, process: subprocess.Popen, port: int, ids: dict[str, str], url: str) -> None:
        self.process, self.port, self.ids, self.url = process, port, ids, url

    def get(self, path: str, headers: dict[str, str] | None = None) -> tuple[int, str, dict[str, str]]:
        request = urllib.request.Request(f"http://127.0.0.1:{self.port}{path}", headers=headers or {})
        try:
            with urllib.request.urlopen(request, timeout=60) as response:
                return response.status, response.read().decode(), dict(response.headers)
        except urllib.error.HTTPError as error:
            return error.code, error.read().decode(), dict(error.headers)

    def built(self, path: str) -> str:
        """A slow part once the server has built it (the first asks start the build)."""
        deadline = time.monotonic() + 120
        while True:
            status, text, _ = self.get(path)
            assert status == 200, text
            if 'data-pending="1"' not in text and '"pending":true' not in text:
                return text
            assert time.monotonic() < deadline, f"{path} still pending"
            time.sleep(0.2)


def start(url: str, *extra: str) -> tuple[subprocess.Popen, int]:
    port = free_port()
    process = varstudy_process("serve", "--db", url, "--port", str(port), *extra)
    line = process.stdout.readline().decode()  # type: ignore[union-attr]
    assert line.startswith("varstudy serve: http://127.0.0.1:"), line
    return process, port


def stop(process: subprocess.Popen) -> str:
    process.send_signal(signal.SIGINT)
    out, _ = process.communicate(timeout=30)
    return out.decode()


@pytest.fixture(scope="module")
def served(tmp_path_factory) -> Iterator[Served]:  # type: ignore[no-untyped-def]
    url = f"sqlite:///{tmp_path_factory.mktemp('serve') / 'varstudy.db'}"
    ids = populate(url)
    process, port = start(url)
    yield Served(process, port, ids, url)
    assert "Traceback" not in stop(process)


def test_the_studies_page_shows_each_study_with_its_progress(served: Served) -> None:
    status, page, _ = served.get("/")
    assert status == 200
    assert f'href="/study/{STUDY}"' in page
    for column in ("queued", "running", "done", "failed", "diverged", "frames/s", "ETA", "scheduler",
                   "last error"):
        assert f"<th>{column}</th>" in page
    assert '<td class="n" data-column="done">4</td>' in page  # two methods x two seeds
    assert '<td data-column="scheduler">tester</td>' in page  # its lease is alive
    assert "ValueError: boom" in page  # the last error, its last line


def test_a_study_page_shows_progress_tables_outliers_and_troubles(served: Served) -> None:
    status, page, _ = served.get(f"/study/{STUDY}")
    assert status == 200 and '<span data-count="done">4</span>' in page and "held by tester" in page
    assert 'data-curves="/study/web/curves.json"' in page and "/static/plotly.min.js" in page
    tables = served.built(f"/study/{STUDY}/fragment/tables")
    assert "<h2>table main</h2>" in tables and "<h2>table rel-std</h2>" in tables
    assert "<b>206.0</b>" in tables  # combined's mean (bold: the column's best), as report prints it
    outliers = served.built(f"/study/{STUDY}/fragment/outliers")
    assert "<h2>outliers</h2>" in outliers
    _, troubles, _ = served.get(f"/study/{STUDY}/fragment/troubles")
    for role, words in (("failed", "ValueError: boom"), ("diverged", "diverged: Q is nan")):
        assert served.ids[role] in troubles and words in troubles
    _, runs, _ = served.get(f"/study/{STUDY}/fragment/runs")
    assert runs.count('<a href="/study/web/run/') == 8


def test_curves_have_the_mean_a_band_and_every_run(served: Served) -> None:
    [task] = json.loads(served.built(f"/study/{STUDY}/curves.json"))["tasks"]
    methods = {m["method"]: m for m in task["methods"]}
    assert task["task"] == "walker_walk" and set(methods) == {"baseline", "combined"}
    combined = methods["combined"]
    assert combined["frames"] == [0, 2000, 4000, 6000, 8000] and combined["runs"] == 2
    # seeds 0 and 1 end at 201 and 211 (+ 1: the mean of two episodes x and x + 2): mean 206
    assert combined["mean"][-1] == pytest.approx(206.0)
    assert combined["low"][-1] <= 206.0 <= combined["high"][-1]
    assert combined["low"][-1] >= 201.0 and combined["high"][-1] <= 211.0
    assert combined["seeds"] == [0, 1] and len(combined["seed_returns"]) == 2  # each run's own line
    assert combined["seed_returns"][1] == pytest.approx([1.0, 53.5, 106.0, 158.5, 211.0])
    # the running run is drawn to its latest evaluation (in progress), beside the finished ones
    assert methods["baseline"]["runs"] == 4  # seeds 0, 1, the diverged and the running run (not failed)


@pytest.mark.parametrize("study", [STUDY, HALF])
@pytest.mark.parametrize("table", ["main", "rel-std", "eval-variance", "ideas"])
@pytest.mark.parametrize("fmt", ["json", "csv", "markdown", "latex"])
def test_a_table_as_text_is_what_varstudy_report_prints(served: Served, study: str, table: str,
                                                        fmt: str) -> None:
    status, text, _ = served.get(f"/study/{study}/table/{table}.{fmt}")
    result = CliRunner().invoke(app, ["report", "--study", study, "--table", table, "--format", fmt,
                                      "--db", served.url])
    assert status == 200 and result.exit_code == 0, result.output
    assert text == result.stdout
    if study == HALF and fmt == "json":  # the note on the method none of whose runs finished
        assert "method 'penalty' is left out: none of its 1 runs finished (1 queued)" in text


def test_the_pages_tables_carry_the_reports_notes(served: Served) -> None:
    tables = served.built(f"/study/{HALF}/fragment/tables")
    assert "note: method &#x27;penalty&#x27; is left out: none of its 1 runs finished (1 queued)" in tables


def test_a_run_page_shows_config_seeds_attempts_evaluations_traces_checkpoints(served: Served) -> None:
    run = served.ids["combined-1"]
    status, page, _ = served.get(f"/study/{STUDY}/run/{run}")
    assert status == 200
    assert "seed 1, init_seed 1, data_seed 1" in page and "&#34;hidden_dim&#34;: 48" in page
    for header in ("host", "device", "precision", "kernels", "torch_threads", "outcome", "error"):
        assert f"<th>{header}</th>" in page
    assert '<td data-column="host">testhost</td>' in page and '<td data-column="precision">fp32</td>' in page
    assert f"/artifacts/{run}/final.pt" in page  # its checkpoint
    assert "evaluation episodes (10)" in page  # 5 evaluations x 2 episodes
    _, text, _ = served.get(f"/study/{STUDY}/run/{run}/run.json")
    data = json.loads(text)
    assert data["curve"]["frames"] == [0, 2000, 4000, 6000, 8000]
    assert data["curve"]["returns"][-1] == pytest.approx(211.0)
    assert set(data["traces"]) == {"mean_abs_action", "pre_tanh_norm", "actor_grad_norm", "critic_grad_norm",
                                   "mean_q", "q_change"}
    assert data["traces"]["mean_q"]["values"] == pytest.approx([7.1] * 4)


def test_a_running_runs_curve_shows_before_it_finishes(served: Served) -> None:
    _, text, _ = served.get(f"/study/{STUDY}/run/{served.ids['running']}/run.json")
    data = json.loads(text)
    assert data["run"]["status"] == "running" and data["curve"]["frames"] == [0, 2000]


def test_the_failed_runs_page_has_each_attempts_error(served: Served) -> None:
    _, page, _ = served.get(f"/study/{STUDY}/run/{served.ids['failed']}")
    assert page.count("ValueError: boom") == 3 and "Traceback (most recent" not in page


HOSTILE = [
    "/study/%27%20OR%201%3D1%20--",
    "/study/web%27%3B%20DROP%20TABLE%20runs%3B--",
    "/study/%3Cscript%3Ealert(1)%3C%2Fscript%3E",
    "/study/" + "x" * 5000,
    "/study/%00",
    "/study/%F0%9F%98%80",
    "/study/web/run/..%2F..%2Fetc%2Fpasswd",
    "/study/web/run/%27%20OR%20%271%27%3D%271",
    "/study/web/run/r1-%3Cimg%20src%3Dx%3E/run.json",
    "/study/web/table/ideas.exe",
    "/study/web/table/%3Cb%3E.json",
    "/study/web/table/outliers.json",
    "/static/..%2F..%2Fpyproject.toml",
    "/static/app.py",
    "/../../etc/passwd",
    "/study/web/fragment/nothing",
]


@pytest.mark.parametrize("path", HOSTILE)
def test_hostile_paths_get_one_line_and_change_nothing(served: Served, path: str) -> None:
    before = _database_digest(served.url)
    status, page, headers = served.get(path)
    assert status == 404, page
    assert "Traceback" not in page
    if headers["content-type"].startswith("text/html"):  # its error is one paragraph of one line, escaped
        assert "<script>alert" not in page and "<img src" not in page
        message = page.split('<p class="error" id="error">')[1].split("</p>")[0]
        assert "\n" not in message and len(message) < 6000
    else:  # JSON: one line, the name quoted as data
        assert headers["content-type"] == "application/json"
        assert json.loads(page)["error"].count("\n") == 0
    assert _database_digest(served.url) == before


def test_a_query_string_reaches_nothing(served: Served) -> None:
    status, page, _ = served.get(f"/study/{STUDY}?study=%27%3B%20DROP%20TABLE%20runs&token=x")
    assert status == 200 and '<span data-count="done">4</span>' in page


def test_a_foreign_host_header_is_refused_on_loopback(served: Served) -> None:
    status, _, _ = served.get("/", headers={"Host": "attacker.example:8080"})  # DNS rebinding
    assert status == 400


def test_it_listens_on_loopback_only_by_default(served: Served) -> None:
    children = psutil.Process(served.process.pid).net_connections(kind="tcp")
    listening = [c.laddr for c in children if c.status == psutil.CONN_LISTEN]
    assert [(a.ip, a.port) for a in listening] == [("127.0.0.1", served.port)]


@pytest.mark.parametrize(("argv", "words"), [
    (["--host", "0.0.0.0"], "--host 0.0.0.0 would let other machines read the database; give a token"),
    (["--host", "192.168.1.5"], "--host 192.168.1.5 would let other machines"),
    (["--host", "0.0.0.0", "--token", "short"], "--token: expected at least 16 characters"),
    (["--port", "0"], "--port 0: expected a port in 1..65535"),
    (["--port", "70000"], "--port 70000: expected a port in 1..65535"),
])
def test_unsafe_or_bad_settings_are_refused_in_one_line(tmp_path: Path, argv: list[str], words: str) -> None:
    env = {k: v for k, v in os.environ.items() if k != "VARSTUDY_SERVE_TOKEN"}
    result = CliRunner().invoke(app, ["serve", "--db", f"sqlite:///{tmp_path / 'none.db'}", *argv], env=env)
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in result.stderr


def test_a_port_in_use_is_one_line(served: Served) -> None:
    result = CliRunner().invoke(app, ["serve", "--db", served.url, "--port", str(served.port)])
    assert result.exit_code == 2 and "cannot listen there" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_a_missing_database_is_one_line(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["serve", "--db", f"sqlite:///{tmp_path / 'none.db'}",
                                      "--port", str(free_port())])
    assert result.exit_code == 2 and "no database at" in result.stderr
    assert not (tmp_path / "none.db").exists()


def test_a_token_is_asked_of_every_request(served: Served) -> None:
    process, port = start(served.url, "--token", TOKEN)
    try:
        other = Served(process, port, served.ids, served.url)
        assert other.get("/")[0] == 401
        assert other.get("/?token=wrong-token-of-the-same-size")[0] == 401
        assert other.get(f"/study/{STUDY}/curves.json")[0] == 401
        status, _, headers = other.get(f"/?token={quote(TOKEN)}")
        assert status == 200 and f"varstudy_token={TOKEN}" in headers["set-cookie"]
        assert "HttpOnly" in headers["set-cookie"] and "SameSite=Strict" in headers["set-cookie"]
        assert other.get(f"/study/{STUDY}", {"Cookie": f"varstudy_token={TOKEN}"})[0] == 200
        assert other.get(f"/study/{STUDY}", {"Authorization": f"Bearer {TOKEN}"})[0] == 200
    finally:
        stop(process)


def _database_digest(url: str) -> str:
    path = Path(url.removeprefix("sqlite:///"))
    digest = hashlib.sha256(path.read_bytes())
    wal = Path(f"{path}-wal")
    if wal.exists():
        digest.update(wal.read_bytes())
    return digest.hexdigest()


@pytest.mark.postgres
def test_the_pages_on_postgresql() -> None:
    from tests.pg import UNREACHABLE, drop_pg_database, pg_database

    made = pg_database()
    if made is None:
        pytest.skip(UNREACHABLE)
    url, admin = made
    ids = populate(url)
    process, port = start(url)
    try:
        served = Served(process, port, ids, url)
        status, page, _ = served.get(f"/study/{STUDY}")
        assert status == 200 and '<span data-count="done">4</span>' in page
        _, text, _ = served.get(f"/study/{STUDY}/table/main.json")
        result = CliRunner().invoke(app, ["report", "--study", STUDY, "--table", "main", "--format", "json",
                                          "--db", url])
        assert text == result.stdout
        assert served.get(f"/study/{STUDY}/run/{ids['combined-0']}")[0] == 200
    finally:
        stop(process)
        drop_pg_database(url, admin)


def test_the_cli_loads_no_web_library_until_serve_runs() -> None:
    """`varstudy --help` and the read commands stay quick: the web libraries load in serve only."""
    import sys

    probe = ("import sys, varstudy.cli; from varstudy.cli import serve; "
             "print(sorted(m for m in ('starlette', 'uvicorn', 'plotly', 'jinja2') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parent.parent)
    assert out.stdout.strip() == "[]"
