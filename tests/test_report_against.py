"""`varstudy report --against`: our stored runs placed in the published DrQ-v2 runs' distribution.

The reference is the real published curves (two cartpole files, imported with `import-curves`); our
runs are stored through the store with returns chosen to land below, on and above the published
range. Expected numbers are computed here from the CSV files with the csv and statistics modules.
"""

from __future__ import annotations

import csv
import json
import statistics

import pytest
from typer.testing import CliRunner

from agents.config import AgentConfig, Budget, EnvConfig, ObsMode, RunConfig, SeedStreams
from agents.records import EvalRecord
from tests.frames_helpers import CURVES
from varstudy.cli import app
from varstudy.runspec import RunSpec
from varstudy.store import Store

TASKS = ("cartpole_balance", "cartpole_balance_sparse")
OUR_FRAMES = (0, 10000, 20000, 30000, 40000)


def published(task: str, frame: int) -> list[float]:
    """The published returns of `task` at `frame`, one per seed, read with the csv module."""
    with open(f"{CURVES}/dmc_{task}.csv", newline="") as handle:
        return [float(row["episode_reward"]) for row in csv.DictReader(handle) if int(row["frame"]) == frame]


def _spec(task: str, seed: int) -> RunSpec:
    config = RunConfig(
        agent=AgentConfig(),
        env=EnvConfig(task=task, obs=ObsMode.pixels),
        budget=Budget(frames=40000, eval_every_frames=10000, eval_episodes=2),
        seeds=SeedStreams(seed),
    )
    return RunSpec(config, "baseline")


# our final (40k) episodes per (task, seed): below the published min, on a published value, above the max
TIE = published("cartpole_balance", 40000)[1]  # seed 2's 957.23
FINAL = {("cartpole_balance", 0): (420.0, 430.0), ("cartpole_balance", 1): (TIE, TIE),
         ("cartpole_balance", 2): (1000.0, 1000.0),
         ("cartpole_balance_sparse", 0): (1000.0, 1000.0), ("cartpole_balance_sparse", 1): (998.0, 1000.0)}
DIVERGED = ("cartpole_balance", 3)  # stored with records, status diverged: never compared


def _records(task: str, seed: int) -> list[EvalRecord]:
    records = [
        EvalRecord(frame, frame // 2, (100.0 + frame / 1000 + seed, 110.0 + seed))
        for frame in OUR_FRAMES[:-1]
    ]
    return [*records, EvalRecord(40000, 20000, FINAL.get((task, seed), (5.0, 5.0)))]


@pytest.fixture(scope="module")
def db(tmp_path_factory) -> str:
    url = f"sqlite:///{tmp_path_factory.mktemp('against') / 'against.db'}"
    files = [f"{CURVES}/dmc_{task}.csv" for task in TASKS]
    result = CliRunner().invoke(
        app, ["import-curves", *files, "--study", "drqv2", "--method", "drqv2_published", "--db", url]
    )
    assert result.exit_code == 0, result.output
    specs = {
        (s.config.env.task, s.config.seeds.seed): s
        for s in [*(_spec(t, k) for t, k in FINAL), _spec(*DIVERGED)]
    }
    store = Store.open(url)
    store.submit("ours", "", list(specs.values()))
    by_id = {spec.run_id: key for key, spec in specs.items()}
    for claim in store.claim("t", 60, limit=10):
        key = by_id[claim.run_id]
        store.finish_attempt(
            claim.attempt_id, "diverged" if key == DIVERGED else "done", records=_records(*key)
        )
    store.close()
    return url


def _rows(db: str, *extra: str, study: str = "ours") -> tuple[list[dict], list[str]]:
    result = CliRunner().invoke(
        app, ["report", "--study", study, "--against", "drqv2", "-f", "json", "--db", db, *extra]
    )
    assert result.exit_code == 0, result.output
    payload = json.loads(result.output)
    return payload["rows"], payload["notes"]


def test_each_run_is_placed_in_the_published_distribution_at_the_common_frames(db) -> None:
    rows, notes = _rows(db)
    assert sorted({(r["task"], r["frame"]) for r in rows}) == [
        (t, f) for t in TASKS for f in (0, 20000, 40000)
    ]
    assert len(rows) == 3 * 3 + 3 * 2  # the diverged run is left out
    for row in rows:
        values = published(row["task"], row["frame"])
        assert row["ref_n"] == len(values) == 10
        assert row["ref_mean"] == pytest.approx(statistics.fmean(values), abs=1e-9)
        assert row["ref_std"] == pytest.approx(statistics.pstdev(values), abs=1e-9)  # ddof=0 by default
        assert (row["ref_min"], row["ref_max"]) == (min(values), max(values))
    final = {(r["task"], r["seed"]): r for r in rows if r["frame"] == 40000}
    below, tie, above = (final[("cartpole_balance", s)] for s in (0, 1, 2))
    below_min = (below["return"], below["ref_below"], below["percentile"], below["verdict"])
    assert below_min == (425.0, 0, 0.0, "below min")
    smaller = sum(v < TIE for v in published("cartpole_balance", 40000))
    assert smaller == 4 and tie["ref_below"] == 4 and tie["verdict"] == "within"
    assert tie["percentile"] == pytest.approx(100 * (4 + 0.5) / 10)  # a tie counts half
    assert (above["percentile"], above["verdict"]) == (100.0, "above max")
    # the sparse task's published runs all reach 1000 by 40k: std 0, our 1000 sits on it, 999 below it
    on, off = final[("cartpole_balance_sparse", 0)], final[("cartpole_balance_sparse", 1)]
    assert on["ref_std"] == 0.0 and (on["percentile"], on["verdict"]) == (50.0, "within")
    assert (off["return"], off["percentile"], off["verdict"]) == (999.0, 0.0, "below min")
    assert (
        "cartpole_balance at frame 40000: 1 of 3 run(s) within the reference range (median percentile 45)"
        in notes
    )
    assert any(
        n.startswith("cartpole_balance: frames only ours evaluated, not compared: 10000, 30000")
        for n in notes
    )


def test_ddof_task_and_formats(db) -> None:
    rows, _ = _rows(db, "--ddof", "1", "--task", "cartpole_balance_sparse")
    assert {r["task"] for r in rows} == {"cartpole_balance_sparse"}
    assert rows[0]["ref_std"] == pytest.approx(
        statistics.stdev(published("cartpole_balance_sparse", 0)), abs=1e-9
    )
    result = CliRunner().invoke(
        app, ["report", "--study", "ours", "--against", "drqv2", "-f", "csv", "--db", db]
    )
    lines = result.output.splitlines()
    assert lines[0] == ("task,frame,ref_n,ref_mean,ref_std,ref_min,ref_max,method,seed,return,ref_below,"
                        "percentile,verdict")
    result = CliRunner().invoke(app, ["report", "--study", "ours", "--against", "drqv2", "--db", db])
    assert result.exit_code == 0 and "ours against drqv2" in result.output and "below min" in result.output


def test_the_figure_is_written(db, tmp_path) -> None:
    result = CliRunner().invoke(
        app, ["report", "--study", "ours", "--against", "drqv2", "--figure", "against",
              "--out", str(tmp_path), "--db", db],
    )
    assert result.exit_code == 0, result.output
    for suffix in ("png", "pdf"):
        assert (tmp_path / f"against.{suffix}").stat().st_size > 10_000


def test_the_figure_draws_both_studies(db) -> None:
    from varstudy.report.study import Options, against_figure, open_study

    ours, reference = open_study("ours", db), open_study("drqv2", db)
    try:
        figure = against_figure(ours, reference, Options(task="cartpole_balance"))
    finally:
        ours.close(), reference.close()
    (ax,) = figure.axes
    lines = ax.get_lines()
    # 10 published runs up to 60k (one published step past our last frame), their mean, our 3 runs
    assert len(lines) == 10 + 1 + 3
    assert list(lines[0].get_xdata()) == [0, 20000, 40000, 60000]
    assert list(lines[-1].get_xdata()) == list(OUR_FRAMES) and lines[-1].get_ydata()[-1] == 1000.0
    assert ax.get_xlim() == (0, 40000)


@pytest.mark.parametrize(
    ("args", "code", "message"),
    [
        (["--figure", "against", "--out", "x"], 2, "--figure against needs --against STUDY"),
        (
            ["--against", "drqv2", "--figure", "grid", "--out", "x"],
            2,
            "--against draws only --figure against",
        ),
        (["--against", "drqv2", "--table", "main"], 2, "give exactly one of"),
        (["--against", "nope"], 1, "study 'nope' has no runs"),
        (
            ["--against", "drqv2", "--task", "walker_walk"],
            1,
            "no task has finished runs in both ours (none) and drqv2",
        ),
    ],
)
def test_bad_requests_say_why(db, args, code, message) -> None:
    result = CliRunner().invoke(app, ["report", "--study", "ours", *args, "--db", db])
    assert result.exit_code == code, result.output
    assert message in result.output and "Traceback" not in result.output



def _half(db: str) -> str:
    """Study `half` (once per database): its sparse run done, its balance run stopped after two
    evaluations (0 and 10,000), then cancelled; as `pixels-cpu` stood when one run was stopped."""
    store = Store.open(db)
    if "half" not in store.study_names():
        done, stopped = _spec("cartpole_balance_sparse", 7), _spec("cartpole_balance", 7)
        store.submit("half", "", [done, stopped])
        claims = {claim.run_id: claim for claim in store.claim("t", 60, limit=2)}
        store.finish_attempt(claims[done.run_id].attempt_id, "done",
                             records=_records("cartpole_balance_sparse", 7))
        store.finish_attempt(claims[stopped.run_id].attempt_id, "stopped",
                             records=_records("cartpole_balance", 7)[:2])
        assert store.cancel("half").queued == 1
    store.close()
    return "half"


def test_a_task_whose_runs_did_not_finish_is_named_in_a_note(db, tmp_path) -> None:
    """A study stopped part-way: the table compares the finished task and says why the other is
    missing, as does the figure."""
    _half(db)
    rows, notes = _rows(db, study="half")
    assert {r["task"] for r in rows} == {"cartpole_balance_sparse"}
    note = ("method 'baseline' on cartpole_balance is left out: none of its 1 runs there finished "
            "(1 cancelled)")
    assert note in notes
    result = CliRunner().invoke(
        app, ["report", "--study", "half", "--against", "drqv2", "--figure", "against",
              "--out", str(tmp_path), "--db", db],
    )
    assert result.exit_code == 0 and f"note: {note}" in result.output, result.output


def test_in_progress_compares_the_unfinished_runs_too_and_names_them(db) -> None:
    """--in-progress: the stopped-then-cancelled balance run of `half` is compared through its latest
    attempt, at the frames it reached, and a note says it has not finished; without --against the
    flag is refused."""
    _half(db)
    rows, notes = _rows(db, "--in-progress", study="half")
    balance = [(r["frame"], r["return"]) for r in rows if r["task"] == "cartpole_balance"]
    assert balance == [(0, 112.0)]  # the frame-0 episodes of _records(balance, 7): (107 + 117) / 2
    assert ("in progress: cartpole_balance seed 7 has not finished (cancelled, 10,000 frames trained); "
            "its latest attempt's evaluations up to frame 10,000 are compared") in notes
    assert not any("left out" in note for note in notes)
    refused = CliRunner().invoke(app, ["report", "--study", "half", "--table", "main", "--in-progress",
                                       "--db", db])
    assert refused.exit_code == 2 and "--in-progress goes with --against" in refused.stderr
