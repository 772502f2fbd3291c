"""Method labels are stored with the study at submit (studies.method_labels, migration 0010): they
round-trip through SQLite and PostgreSQL, a resubmit replaces them, the report and `varstudy serve`
show them even after the file on disk changed, and a study stored by the previous version (no stored
labels) still reports the labels of its kept file text."""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from sqlalchemy import text
from typer.testing import CliRunner

from agents.records import EvalRecord
from tests.test_serve import start, stop
from varstudy.cli import app
from varstudy.spec import Overrides, StudyPlan, expand, load_spec
from varstudy.store import Store

pytest_plugins = ("tests.store_support",)

ROOT = Path(__file__).resolve().parent.parent
COMBINED = "\n  combined:\n    doc:"  # experiments.yaml's combined method, which sets no label


def labelled_file(path: Path, label: str) -> Path:
    """experiments.yaml with `label: <label>` on its combined method, written to `path`."""
    original = (ROOT / "experiments.yaml").read_text()
    assert original.count(COMBINED) == 1
    path.write_text(original.replace(COMBINED, labelled(COMBINED, label)))
    return path


def labelled(method: str, label: str) -> str:
    """`method` (COMBINED) with `label:` as its first key."""
    return method.replace("\n    doc:", f"\n    label: {label}\n    doc:")


def submitted(url: str, spec: Path, *, finish: bool = True) -> StudyPlan:
    """`varstudy submit SPEC --study smoke` as far as the store (what cli/submit.py hands it), its runs
    then finished with one evaluation each (no training)."""
    plan = expand(load_spec(spec), "smoke", Overrides())
    store = Store.open(url)
    try:
        store.submit("smoke", plan.spec_text, plan.runs, settings=plan.settings, labels=plan.labels)
        if finish:
            for claim in store.claim("test", 60, limit=len(plan.runs)):
                store.finish_attempt(claim.attempt_id, "done", env_info={"frames_done": 2000},
                                     records=[EvalRecord(2000, 1000, (1.0, 3.0))])
    finally:
        store.close()
    return plan


def report_methods(url: str) -> list[str]:
    result = CliRunner().invoke(app, ["report", "--db", url, "--study", "smoke", "--table", "rel-std",
                                      "-f", "json"])
    assert result.exit_code == 0, result.output
    return sorted(row["method"] for row in json.loads(result.stdout)["rows"])


def test_labels_round_trip_through_the_database_and_a_resubmit_replaces_them(tmp_path, store_url) -> None:  # type: ignore[no-untyped-def]
    plan = submitted(store_url, labelled_file(tmp_path / "experiments.yaml", "combined v1"))
    assert plan.labels == {"baseline": "baseline", "combined": "combined v1"}  # every method, name if unset
    store = Store.open(store_url)
    try:
        assert store.study_labels("smoke") == {"baseline": "baseline", "combined": "combined v1"}
        assert store.study_labels("no-such-study") is None
        # README's query gives one row per method, on either database
        each = ("json_each_text(s.method_labels::json)" if store_url.startswith("postgresql")
                else "json_each(s.method_labels)")
        with store.engine.connect() as connection:
            rows = connection.execute(text(f"SELECT s.name, m.key, m.value FROM studies s, {each} m "
                                           "ORDER BY m.key")).all()
        assert [tuple(r) for r in rows] == [("smoke", "baseline", "baseline"),
                                            ("smoke", "combined", "combined v1")]
        # a resubmit from an edited file replaces them; a submit that passes none keeps them
        edited = labelled_file(tmp_path / "experiments.yaml", "combined v2")
        again = expand(load_spec(edited), "smoke", Overrides())
        assert store.submit("smoke", again.spec_text, again.runs, labels=again.labels).new == 0
        assert store.study_labels("smoke") == {"baseline": "baseline", "combined": "combined v2"}
        store.submit("smoke", again.spec_text, again.runs)
        assert store.study_labels("smoke") == {"baseline": "baseline", "combined": "combined v2"}
    finally:
        store.close()
    assert report_methods(store_url) == ["baseline", "combined v2"]


def test_the_report_and_the_page_keep_the_stored_label_after_the_file_changes(tmp_path) -> None:  # type: ignore[no-untyped-def]
    url = f"sqlite:///{tmp_path / 'v.db'}"
    spec = labelled_file(tmp_path / "experiments.yaml", "combined v1")
    submitted(url, spec)
    labelled_file(spec, "combined v2")  # the file on disk moves on; the study was submitted under v1
    assert report_methods(url) == ["baseline", "combined v1"]
    # the kept file text replaced as well, by a submit that stores no labels: the labels stand alone
    plan = expand(load_spec(spec), "smoke", Overrides())
    store = Store.open(url)
    store.submit("smoke", plan.spec_text, plan.runs)
    assert "combined v2" in (store.study_spec_text("smoke") or "")
    store.close()
    assert report_methods(url) == ["baseline", "combined v1"]
    process, port = start(url)
    try:
        deadline, address = time.monotonic() + 120, f"http://127.0.0.1:{port}/study/smoke/curves.json"
        while True:  # built in the background on the first ask
            with urllib.request.urlopen(address, timeout=60) as page:
                curves = json.loads(page.read())
            if not curves.get("pending"):
                break
            assert time.monotonic() < deadline, "curves still pending"
            time.sleep(0.2)
    finally:
        assert "Traceback" not in stop(process)
    [task] = curves["tasks"]
    assert sorted(m["method"] for m in task["methods"]) == ["baseline", "combined v1"]


def _varstudy(*argv: str) -> subprocess.CompletedProcess[str]:
    command = [str(Path(sys.executable).with_name("varstudy")), *argv]
    return subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"})


def test_a_study_of_the_previous_version_reports_its_files_labels_until_a_resubmit_stores_them(
    tmp_path: Path,
) -> None:
    """tests/store_assets/smoke-done-8ec406a.db (schema 0008, four done runs); its kept file text given a
    label for `combined`, as a study whose file set one would have."""
    db = tmp_path / "smoke.db"
    shutil.copy(ROOT / "tests" / "store_assets" / "smoke-done-8ec406a.db", db)
    with sqlite3.connect(db) as connection:
        kept = connection.execute("SELECT spec_text FROM studies WHERE name = 'smoke'").fetchone()[0]
        assert kept.count(COMBINED) == 1
        connection.execute("UPDATE studies SET spec_text = ? WHERE name = 'smoke'",
                           (kept.replace(COMBINED, labelled(COMBINED, "combined (old file)")),))
    url = f"sqlite:///{db}"
    upgraded = _varstudy("db", "upgrade", "--db", url)
    assert upgraded.returncode == 0, upgraded.stderr
    with sqlite3.connect(db) as connection:
        assert connection.execute("SELECT method_labels FROM studies").fetchall() == [(None,)]
    assert report_methods(url) == ["baseline", "combined (old file)"]
    # a real `varstudy submit` of the study (its runs all done: nothing trains) stores today's labels
    again = _varstudy("submit", "experiments.yaml", "--study", "smoke", "--db", url,
                      "--artifacts", str(tmp_path / "artifacts"))
    assert again.returncode == 0, again.stderr
    with sqlite3.connect(db) as connection:
        [(stored,)] = connection.execute("SELECT method_labels FROM studies").fetchall()
    assert json.loads(stored) == {"baseline": "baseline", "combined": "combined"}
    assert report_methods(url) == ["baseline", "combined"]
