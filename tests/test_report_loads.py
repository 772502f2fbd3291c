"""The report reads only what it shows: the same tables, figures and page from the store's selected loads
(`open_study`) as from the whole frames (`load_study`), on a study written through the store."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
from matplotlib.figure import Figure
from pandas.testing import assert_frame_equal
from rich.console import Console

from agents.config import AgentConfig, Budget, EnvConfig, ObsMode, RunConfig, SeedStreams
from agents.records import EpisodeRecord, EvalRecord, TraceRecord
from varstudy.analysis.frames import eval_curves
from varstudy.report import html as html_page
from varstudy.report.run import Request, execute
from varstudy.report.study import FIGURES, TABLES, Options, StudyData, load_study, open_study
from varstudy.runspec import RunSpec
from varstudy.store import Store
from varstudy.store.models import TRACE_METRICS

METHODS = {"baseline": {}, "penalty": {"action_penalty": 1e-6}}
TASKS = ("walker_walk", "hopper_hop")
SEEDS = 6
EVAL_FRAMES = (0, 2000, 4000, 6000)
OPTIONS = Options(reps=30)


def _spec(method: str, task: str, seed: int, init: int, kind: str = "train", p: float = 0.0) -> RunSpec:
    config = RunConfig(
        agent=AgentConfig(**METHODS[method]),
        env=EnvConfig(task=task, obs=ObsMode.states),
        budget=Budget(frames=6000, eval_every_frames=2000, eval_episodes=3),
        seeds=SeedStreams(seed, init_seed=init, data_seed=init),
        kind=kind,
        random_action_prob=p,
    )  # type: ignore[arg-type]
    return RunSpec(config, method, f"p={p}" if kind == "evaluate" else "")


def _records(spec: RunSpec, rng: np.random.Generator) -> list:
    fails = spec.method == "baseline" and spec.config.seeds.seed == SEEDS - 1
    level = 20.0 if fails else 800.0 + 50 * rng.standard_normal()
    if spec.config.kind == "evaluate":
        p = spec.config.random_action_prob
        return [
            EvalRecord(6000, 3000, tuple(float(v) for v in 800 * (1 - p) + 20 * rng.standard_normal(3)), p)
        ]
    records: list = []
    for frame in EVAL_FRAMES:
        returns = [float(v) for v in level * frame / 6000 + 30 * rng.standard_normal(3)]
        if (spec.method, spec.task, spec.config.seeds.seed, frame) == ("penalty", "hopper_hop", 1, 4000):
            returns[1] = math.nan  # pandas' mean skips it; the evaluations summary stores NaN
        records.append(EvalRecord(frame, frame // 2, tuple(returns)))
    records += [
        EpisodeRecord(1000 * (i + 1), 500 * (i + 1), i, level * i / 6 + float(rng.standard_normal()), 1000)
        for i in range(6)
    ]
    for u in range(8):
        metrics = {name: float(rng.random()) for name in TRACE_METRICS}
        metrics |= {
            "mean_abs_action": 0.99 if fails else 0.5,
            "actor_grad_norm": (1e-5 if fails else 0.1) * (1 + u / 10),
            "mean_q": float(u + rng.standard_normal()),
        }
        records.append(TraceRecord(1000 * (u + 1), 500 * (u + 1), 100 * u, **metrics))
    return records


@pytest.fixture(scope="module")
def url(tmp_path_factory) -> str:
    url = f"sqlite:///{tmp_path_factory.mktemp('loads') / 'study.db'}"
    specs = [_spec(m, t, s, s // 2) for m in METHODS for t in TASKS for s in range(SEEDS)]
    specs += [_spec("baseline", TASKS[0], s, s, "evaluate", p) for p in (0.0, 0.5, 1.0) for s in range(2)]
    store = Store.open(url)
    store.submit("s", "", specs)
    by_id = {spec.run_id: spec for spec in specs}
    rng = np.random.default_rng(0)
    while claims := store.claim("t", 60, limit=50):
        for claim in sorted(claims, key=lambda c: c.run_id):
            store.finish_attempt(claim.attempt_id, "done", records=_records(by_id[claim.run_id], rng))
    store.close()
    return url


@pytest.fixture(scope="module")
def whole(url: str) -> StudyData:
    return load_study("s", url)


@pytest.fixture
def lazy(url: str):
    data = open_study("s", url)
    yield data
    data.close()


def drawn(figure: Figure) -> list:
    """What a figure shows: per axes its title, labels, every line's points, bars and bands."""
    return [(ax.get_title(), ax.get_ylabel(), [line.get_xydata() for line in ax.lines],
             [(p.get_x(), p.get_height()) for p in ax.patches], len(ax.collections)) for ax in figure.axes]


def assert_same_drawing(a: Figure, b: Figure) -> None:
    left, right = drawn(a), drawn(b)
    assert len(left) == len(right)
    for (t1, y1, lines1, bars1, bands1), (t2, y2, lines2, bars2, bands2) in zip(left, right, strict=True):
        assert (t1, y1, bands1) == (t2, y2, bands2)
        assert len(lines1) == len(lines2) and len(bars1) == len(bars2)
        np.testing.assert_allclose(np.array(bars1, dtype=float), np.array(bars2, dtype=float), rtol=1e-12)
        for l1, l2 in zip(lines1, lines2, strict=True):
            # SQL's mean and pandas' may differ in the last bit
            np.testing.assert_allclose(l1, l2, rtol=1e-12)


def test_the_curve_from_eval_means_is_the_curve_from_the_episodes(whole, lazy) -> None:
    from_episodes = eval_curves(whole.evals)
    from_means = eval_curves(lazy.curves())
    assert lazy.source is not None and [load.kind for load in lazy.source.loads] == [
        "runs",
        "eval means (all runs)",
    ]
    columns = ["run_id", "method", "variant", "task", "seed", "frame", "mean_return"]
    # eval_curves keeps p = 0: the train runs and two evaluate runs
    assert len(from_means) == len(from_episodes) == 24 * 4 + 2
    assert_frame_equal(from_means[columns], from_episodes[columns], check_exact=False, rtol=1e-12)
    # the NaN episode: the mean of the two others, both ways
    assert from_episodes["mean_return"].notna().all()


@pytest.mark.parametrize("name", list(FIGURES))
def test_every_figure_draws_the_same_from_its_own_rows(name, whole, lazy) -> None:
    assert_same_drawing(FIGURES[name](lazy, OPTIONS), FIGURES[name](whole, OPTIONS))
    assert lazy.source is not None
    traced = [load for load in lazy.source.loads if load.kind.startswith("traces")]
    if name == "grid":  # four runs' traces, the paper's two trace rows (grad norm, |a|): 4 x 8 rows
        assert [(t.kind, t.rows) for t in traced] == [("traces (4 runs, 2 metrics)", 32)]
    if name in ("qstab", "qdiff"):  # one task (12 runs), one metric
        assert [(t.kind, t.rows) for t in traced] == [("traces (12 runs, 1 metrics)", 96)]
    if name not in ("grid", "grid-population", "sparse-motivation", "qstab", "qdiff"):
        assert not traced and not any(load.kind.startswith("episodes") for load in lazy.source.loads)
    assert not any(
        load.kind.startswith("last evaluations") and load.rows > 3 * 30 for load in lazy.source.loads
    )


def _output(request: Request, options: Options, data: StudyData) -> str:
    out = io.StringIO()
    assert execute(request, options, data, Console(file=out, width=300)) == 0
    return out.getvalue()


@pytest.mark.parametrize("frame", [None, 4000])
def test_tables_and_extras_print_the_same(frame, whole, url) -> None:
    options = Options(reps=30, frame=frame)
    requests = [Request("s", table=name, fmt="csv") for name in TABLES]
    requests += [
        Request("s", outliers=True, fmt="csv"),
        Request("s", reliability=True, fmt="csv"),
        Request("s", seeds_needed=True, fmt="csv"),
        Request("s", compare=("penalty", "baseline"), fmt="csv"),
    ]
    for request in requests:
        got, expected = _lazy_output(request, options, url), _output(request, options, whole)
        # its over-time columns come from the curves: SQL's means, to the last bit or so
        if request.reliability:
            (words, values), (words_expected, values_expected) = _numbers(got), _numbers(expected)
            assert words == words_expected and values == pytest.approx(
                values_expected, rel=1e-12, nan_ok=True
            )
            request = Request("s", reliability=True)  # rounded as printed: the same
            got, expected = _lazy_output(request, options, url), _output(request, options, whole)
        assert got == expected, request
    outliers = _output(Request("s", outliers=True, fmt="csv"), Options(), whole)
    assert outliers.count("baseline") == 2 and "True,True" in outliers  # the two failing runs, with evidence


def _lazy_output(request: Request, options: Options, url: str) -> str:
    lazy = open_study("s", url)
    try:
        return _output(request, options, lazy)
    finally:
        lazy.close()


def _numbers(text: str) -> tuple[list[str], list[float]]:
    """A CSV's words and its numbers (NaN for an empty cell), apart."""
    words, values = [], []
    for cell in (cell for line in text.splitlines() for cell in line.split(",")):
        try:
            values.append(float(cell or "nan"))
        except ValueError:
            words.append(cell)
    return words, values


def test_outliers_read_only_their_cells_early_traces(lazy) -> None:
    """The rows read, counted by hand: the outliers are in two cells (baseline on each task, SEEDS runs
    each); their curves and their traces are read, no other run's, and no episode."""
    _output(Request("s", outliers=True, fmt="csv"), Options(), lazy)
    assert lazy.source is not None
    loads = {load.kind.split(" (")[0]: load for load in lazy.source.loads}
    assert len(loads) == len(lazy.source.loads)  # each read once
    assert set(loads) == {"runs", "last evaluations", "runs with traces", "eval means", "traces"}
    cell_runs, traces_per_run = len(TASKS) * SEEDS, 8
    trained = len(METHODS) * len(TASKS) * SEEDS
    assert loads["runs"].rows == trained + 6  # and the six evaluate runs
    assert loads["eval means"].rows == cell_runs * len(EVAL_FRAMES)
    assert loads["traces"].rows == cell_runs * traces_per_run < trained * traces_per_run


def test_the_page_is_the_same_and_reads_each_selection_once(whole, lazy, tmp_path) -> None:
    assert html_page.page_sections(lazy, OPTIONS) == html_page.page_sections(whole, OPTIONS)
    assert lazy.source is not None
    kinds = [load.kind for load in lazy.source.loads]
    assert len(kinds) == len(set(kinds))
    # outliers' cells, the grids' cell, the q task
    assert sum(kind.startswith("traces") for kind in kinds) == 3
    assert sum(kind.startswith("eval means") for kind in kinds) == 1
