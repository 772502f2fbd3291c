"""The repository's experiments.yaml against the paper: counts, shared runs, seed streams, hashes."""

from collections import Counter
from pathlib import Path

import pytest

from agents.config import QReduce
from varstudy.runspec import RunSpec
from varstudy.spec import Overrides, Spec, StudyPlan, expand, load_spec, parse_spec
from varstudy.spec.expansion import validate_all

ROOT = Path(__file__).resolve().parents[1]

# study -> (train runs, evaluate runs), from the paper's tables and figures
PAPER_COUNTS = {
    "verify": (5 * 40, 0),  # figure 1: baseline, 40 seeds, 5 tasks
    "reseed": (5 * 10 * 2, 0),  # ten init/data pairs x two runs, every task
    "random-action": (5 * 10, 5 * 10 * 11),  # ten final baseline policies per task x p = 0, 0.1, ..., 1
    "features": (3 * 5 * 10, 0),  # 5 methods x 5 tasks x 10 seeds; the 2 pretrain methods wait for verify
    "ideas": (11 * 5 * 10, 0),  # 11 methods x 5 tasks x 10 seeds
    "main": (2 * 5 * 40, 0),  # baseline vs combined, 40 seeds
    # 40 seeds on main's tasks, 10 elsewhere; combined++ 10
    "more-tasks": (2 * 5 * 40 + 2 * 16 * 10 + 21 * 10, 0),
    "sparse": (8 * 4 * 10, 0),  # 8 rows x 4 sparse tasks x 10 seeds
    "critic-ablation": (4 * 4 * 10, 0),
    "critic-norm": (3 * 1 * 10, 0),
    "lr": (2 * 4 * 10, 0),  # baseline, combined x 4 learning rates on walker
    "high-lr": (2 * 4 * 10, 0),  # 4 tasks at lr 1e-3
    "high-lr-cheetah-quadruped": (2 * 2 * 10 * 2, 0),  # lr 1e-3 and the default 1e-4 (more-tasks' runs)
    "eval-variance": (5 * 10, 0),
    "tune-lambda": (5 + 6 * 5, 0),  # baseline + 6 values of lambda, hopper, 5 seeds
    "quick": (2 * 3, 0),
    "smoke": (2 * 2, 0),
    "lr-cpu": (2 * 2 * 5, 0),  # docs/results: baseline, combined x lr 1e-4, 1e-3 x 5 seeds, states
    "pnorm-cpu": (2 * 3, 0),  # baseline vs both pnorm at lr 1e-3, 3 seeds
    "sac-vs-drqv2-cpu": (2 * 5, 0),  # SB3 SAC vs DrQ-v2 baseline (lr-cpu's runs), 5 seeds
    "pixels-cpu": (2, 0),  # baseline from pixels on the two cartpole balance tasks
}


@pytest.fixture(scope="module")
def spec() -> Spec:
    return load_spec(ROOT / "experiments.yaml")


@pytest.fixture(scope="module")
def plans(spec: Spec) -> dict[str, StudyPlan]:
    return validate_all(spec, hashed=True)


def ids(plan: StudyPlan, method: str | None = None, **where: object) -> list[str]:
    return [r.run_id for r in select(plan, method, **where)]


def select(plan: StudyPlan, method: str | None = None, **where: object) -> list[RunSpec]:
    found = [r for r in plan.runs if method is None or r.method == method]
    for key, value in where.items():
        found = [r for r in found if _attr(r, key) == value]
    return found


def _attr(run: RunSpec, key: str) -> object:
    return {"task": run.task, "seed": run.config.seeds.seed, "variant": run.variant, "kind": run.config.kind}[
        key
    ]


def test_every_declared_study_expands_to_the_papers_counts(spec: Spec, plans: dict[str, StudyPlan]) -> None:
    assert set(plans) == set(PAPER_COUNTS)
    drafts = validate_all(spec)  # what load_spec checks: the same runs without the content hashes
    assert {name: len(plan.runs) for name, plan in drafts.items()} == {
        n: len(p.runs) for n, p in plans.items()
    }
    for name, (train, evaluate) in PAPER_COUNTS.items():
        kinds = Counter(r.config.kind for r in plans[name].runs)
        assert (kinds["train"], kinds["evaluate"]) == (train, evaluate), name
        assert len(set(plans[name].run_ids)) == len(plans[name].runs), name


def test_ideas_has_eleven_methods_on_five_tasks(plans: dict[str, StudyPlan]) -> None:
    grid = Counter((r.method, r.task) for r in plans["ideas"].runs)
    assert len({m for m, _ in grid}) == 11 and len({t for _, t in grid}) == 5
    assert set(grid.values()) == {10}


def test_baseline_runs_are_shared_across_tables(plans: dict[str, StudyPlan]) -> None:
    verify = set(ids(plans["verify"]))
    main_baseline = ids(plans["main"], "baseline")
    assert set(main_baseline) == verify
    first_ten = {r.run_id for r in select(plans["main"], "baseline") if r.config.seeds.seed < 10}
    for study in ("ideas", "features", "eval-variance"):
        assert set(ids(plans[study], "baseline")) == first_ten, study
    assert set(ids(plans["eval-variance"])) <= verify
    assert (
        set(ids(plans["lr"], "baseline", variant=""))
        == set(ids(plans["verify"], task="walker_walk")) & first_ten
    )
    assert set(ids(plans["lr"], "combined", variant="")) <= set(ids(plans["main"], "combined"))
    more = plans["more-tasks"]
    assert set(ids(plans["main"])) <= set(more.run_ids)
    assert set(ids(plans["high-lr"], "combined")).isdisjoint(ids(plans["main"]))


def test_the_sparse_and_critic_tables_share_their_common_rows(plans: dict[str, StudyPlan]) -> None:
    sparse, critic = plans["sparse"], plans["critic-ablation"]
    assert ids(sparse, "combined") == ids(critic, "combined")
    assert set(sparse.run_ids) & set(critic.run_ids) == set(ids(sparse, "combined")) | set(
        ids(sparse, "avg_critic")
    )
    assert len(set(sparse.run_ids) & set(critic.run_ids)) == 2 * 4 * 10
    some = select(critic, "avg_critic")[0].config.agent
    assert (some.critic_target_q, some.actor_q, some.normalization.value) == (
        QReduce.avg,
        QReduce.min,
        "both_pnorm",
    )


def test_combined_pp_is_ssl_plus_ac_on_independent_seeds(plans: dict[str, StudyPlan]) -> None:
    pp = select(plans["more-tasks"], "combined_pp")
    ssl_ac = select(plans["sparse"], "ssl_ac")
    assert pp[0].config.agent == ssl_ac[0].config.agent
    assert {r.config.seeds.seed for r in pp} == set(range(10))
    assert set(ids(plans["more-tasks"])).isdisjoint(plans["sparse"].run_ids)


def test_reseed_pairs_share_exactly_init_and_data_streams(plans: dict[str, StudyPlan]) -> None:
    reseed, verify = plans["reseed"], set(plans["verify"].run_ids)
    pairs: dict[tuple[str, int, int], list[RunSpec]] = {}
    for run in reseed.runs:
        streams = run.config.seeds
        pairs.setdefault((run.task, streams.init_seed, streams.data_seed), []).append(run)
    assert len(pairs) == 5 * 10 and all(len(p) == 2 for p in pairs.values())
    for (_task, init, data), (a, b) in pairs.items():
        assert init == data and a.config.seeds.seed != b.config.seeds.seed
        assert (
            a.config.agent == b.config.agent
            and a.config.env == b.config.env
            and a.config.budget == b.config.budget
        )
        assert a.run_id in verify and b.run_id not in verify  # the first run of pair k is verify's seed k
    init_data = {(k[0], k[1]) for k in pairs}
    assert len(init_data) == 50  # ten distinct combinations per task


def test_random_action_evaluates_final_policies_of_verify_runs(plans: dict[str, StudyPlan]) -> None:
    plan, verify = plans["random-action"], {r.run_id: r for r in plans["verify"].runs}
    evaluations = select(plan, kind="evaluate")
    probs = sorted({r.config.random_action_prob for r in evaluations})
    assert probs == pytest.approx([i / 10 for i in range(11)])
    assert {r.variant for r in evaluations} >= {"p=0", "p=0.1", "p=1"}
    for run in evaluations:
        (dependency,) = run.depends_on
        source = verify[dependency.run_id]
        assert dependency.checkpoint == "final" and source.config.seeds.seed < 10
        assert run.config.agent == source.config.agent and run.task == source.task
        assert run.variant == f"p={run.config.random_action_prob:g}"
    assert {d.run_id for r in evaluations for d in r.depends_on} == set(ids(plan, kind="train"))


class FakeResults:
    """Every listed run done with final return `score(seed)` and every checkpoint saved."""

    def __init__(self, score) -> None:  # type: ignore[no-untyped-def]
        self.score, self.seeds = score, {}

    def results(self, run_ids):  # type: ignore[no-untyped-def]
        return {run_id: ("done", self.score(self.seeds[run_id])) for run_id in run_ids}

    def has_checkpoint(self, run_id: str, checkpoint: str) -> bool:
        return True


def _fake(spec: Spec, score, **overrides: object) -> FakeResults:  # type: ignore[no-untyped-def]
    fake = FakeResults(score)
    fake.seeds = {r.run_id: r.config.seeds.seed for r in expand(spec, "verify", Overrides(**overrides)).runs}
    return fake


def test_pretrain_waits_for_verify_then_depends_on_its_chosen_run_at_episode_500(
        spec: Spec, plans: dict[str, StudyPlan]) -> None:
    assert Counter(m for m, _, _ in plans["features"].deferred) == {"pretrain": 50, "pretrain_small_lr": 50}
    assert "no database to read them from" in plans["features"].deferred_lines()[0]
    # seed s of verify scores s (0..39, mean 19.5): seed 20 is the smallest above the mean
    plan = expand(spec, "features", sources=_fake(spec, float))
    tasks = {r.run_id: r.task for r in plans["verify"].runs}
    verify = {(r.task, r.config.seeds.seed): r.run_id for r in plans["verify"].runs}
    assert not plan.deferred and len(plan.runs) == 5 * 5 * 10
    for method, scale in (("pretrain", 1.0), ("pretrain_small_lr", 0.1)):
        runs = select(plan, method)
        assert len(runs) == 50
        for run in runs:
            assert run.config.agent.encoder_init == "pretrained"
            assert run.config.agent.pretrained_encoder_lr_scale == scale
            assert [(d.run_id, d.checkpoint) for d in run.depends_on] == [
                (verify[(run.task, 20)], "frame=500000")
            ]
    assert len(plan.choices) == 5 and "seed 20, final return 20.0, mean 19.5" in plan.choices[0]
    assert all(tasks[d.run_id] == r.task for r in plan.runs for d in r.depends_on)
    assert plans["verify"].settings.checkpoint_frames == (500_000,)


def test_lr_sweep_variants(plans: dict[str, StudyPlan]) -> None:
    lrs = Counter((r.variant, r.config.agent.lr) for r in plans["lr"].runs)
    # the default lr is labelled like main's runs (they are main's runs); the others name their lr
    assert lrs == {("", 1e-4): 20, ("lr=0.0003", 3e-4): 20, ("lr=0.001", 1e-3): 20, ("lr=0.003", 3e-3): 20}
    assert {r.config.agent.lr for r in plans["high-lr"].runs} == {1e-3}
    cheetah = plans["high-lr-cheetah-quadruped"]
    assert set(ids(cheetah, variant="")) <= set(plans["more-tasks"].run_ids)  # the default lr: nothing new
    assert {r.variant for r in cheetah.runs} == {"", "lr=0.001"} and len(ids(cheetah, variant="")) == 40


def test_quick_and_smoke_are_small_states_studies(plans: dict[str, StudyPlan]) -> None:
    for name, frames in (("quick", 20_000), ("smoke", 2_000)):
        runs = plans[name].runs
        assert {r.config.env.obs.value for r in runs} == {"states"}
        assert {r.config.budget.frames for r in runs} == {frames}
        assert {r.method for r in runs} == {"baseline", "combined"}
        assert plans[name].settings.checkpoint_frames == ()
    assert frames % 1000 == 0 and plans["smoke"].runs[0].config.agent.num_seed_frames == 1000


def test_overrides_shrink_a_study_and_change_the_ids(spec: Spec, plans: dict[str, StudyPlan]) -> None:
    small = expand(
        spec, "ideas", Overrides(seeds=3, obs="states", sets=("budget.frames=20000", "agent.lr=3e-4"))
    )
    assert len(small.runs) == 11 * 5 * 3
    assert {(r.config.env.obs.value, r.config.budget.frames, r.config.agent.lr) for r in small.runs} == {
        ("states", 20_000, 3e-4)}
    assert set(small.run_ids).isdisjoint(plans["ideas"].run_ids)
    assert small.overrides == (
        "--set budget.frames=20000",
        "--set agent.lr=3e-4",
        "--seeds 3",
        "--obs states",
    )
    more = expand(spec, "verify", Overrides(seeds=3, sets=("budget.frames=20000",)))
    assert set(
        ids(expand(spec, "main", Overrides(seeds=3, sets=("budget.frames=20000",))), "baseline")
    ) == set(more.run_ids)
    assert len(expand(spec, "reseed", Overrides(seeds=3)).runs) == 5 * 3 * 2


def test_pretrain_checkpoint_scales_with_the_budget(spec: Spec) -> None:
    small = dict(seeds=2, sets=("budget.frames=20000",))
    plan = expand(spec, "features", Overrides(**small), sources=_fake(spec, float, **small))  # type: ignore[arg-type]
    checkpoints = {d.checkpoint for r in plan.runs for d in r.depends_on}
    assert checkpoints == {"frame=10000"}
    # the source study saves what its dependants need, at its own budget
    assert expand(spec, "verify", Overrides(**small)).settings.checkpoint_frames == (10_000,)  # type: ignore[arg-type]
    evaluate = expand(spec, "random-action", Overrides(seeds=2, obs="states"))
    assert len(evaluate.runs) == 5 * 2 * 11 + 5 * 2


def test_run_settings_reach_the_plan_without_changing_ids(spec: Spec, plans: dict[str, StudyPlan]) -> None:
    assert (
        plans["critic-norm"].settings.trace_every_updates == 10
        and plans["verify"].settings.trace_every_updates == 100
    )
    plan = expand(
        spec, "verify", Overrides(sets=("run.trace_every_updates=7", "run.checkpoint_frames=1000,2000"))
    )
    # + features' source
    assert (plan.settings.trace_every_updates, plan.settings.checkpoint_frames) == (7, (1000, 2000, 500_000))
    assert plan.run_ids == plans["verify"].run_ids
    assert plan.spec_text == (ROOT / "experiments.yaml").read_text()


HASH_BASE = """\
defaults:
  budget: {frames: 1_000_000, eval_every_frames: 10_000, eval_episodes: 10}
methods:
  baseline: {}
  fast: {lr: 1e-4, action_penalty: 1.0e-6, normalization: both_pnorm}
studies:
  s: {methods: [baseline, fast], tasks: [walker_walk, hopper_hop], seeds: 2}
"""

HASH_SAME = """\
# the same study, written differently
studies:
  s:
    seeds: {start: 0, count: 2}
    tasks:
      - walker_walk
      - hopper_hop
    methods: [baseline, fast]   # a comment
methods:
  fast:
    label: a label is not hashed
    normalization: "both_pnorm"
    action_penalty: 0.000001
    lr: 0.0001
  baseline: {doc: nor is a doc}
defaults:
  run: {trace_every_updates: 5}   # worker settings are not hashed
  budget:
    eval_episodes: 10
    frames: 1000000
    eval_every_frames: 1.0e+4
"""


def test_ids_are_stable_under_order_comments_formatting_and_number_spelling() -> None:
    a = expand(parse_spec(HASH_BASE), "s").run_ids
    b = expand(parse_spec(HASH_SAME), "s").run_ids
    assert len(a) == 8 and sorted(a) == sorted(b)
    restated = HASH_BASE.replace(
        "baseline: {}", "baseline: {lr: 0.0001, critic_target_tau: 0.01, batch_size: 256}"
    )
    assert expand(parse_spec(restated), "s").run_ids == a  # restating a default is no change


@pytest.mark.parametrize(("old", "new"), [
    ("lr: 1e-4", "lr: 3e-4"),
    ("action_penalty: 1.0e-6", "action_penalty: 1.0e-5"),
    ("normalization: both_pnorm", "normalization: actor_pnorm"),
    ("frames: 1_000_000", "frames: 500_000"),
    ("eval_every_frames: 10_000", "eval_every_frames: 20_000"),
    ("eval_episodes: 10", "eval_episodes: 11"),
    ("defaults:\n", "defaults:\n  env: {action_repeat: 4}\n"),
    ("defaults:\n", "defaults:\n  env: {obs: states}\n"),
    ("defaults:\n", "defaults:\n  agent: {stddev_schedule: 'linear(1.0,0.1,100000)'}\n"),
])
def test_any_change_to_what_is_trained_changes_every_affected_id(old: str, new: str) -> None:
    base = expand(parse_spec(HASH_BASE), "s")
    changed = expand(parse_spec(HASH_BASE.replace(old, new)), "s")
    before = {(r.method, r.task, r.config.seeds.seed): r.run_id for r in base.runs}
    after = {(r.method, r.task, r.config.seeds.seed): r.run_id for r in changed.runs}
    differing = {k for k in before if before[k] != after[k]}
    touched = (
        {k for k in before if k[0] == "fast"} if old.startswith(("lr", "action", "normal")) else set(before)
    )
    assert differing == touched


def test_seeds_and_tasks_change_ids() -> None:
    runs = expand(parse_spec(HASH_BASE), "s").runs
    assert len({r.run_id for r in runs}) == len(runs) == 8
    shifted = expand(parse_spec(HASH_BASE.replace("seeds: 2", "seeds: {start: 1, count: 2}")), "s")
    # seed 1 is shared, seeds 0 and 2 are not
    assert len(set(r.run_id for r in runs) & set(shifted.run_ids)) == 4


def test_command_line_values_hash_like_file_values() -> None:
    from_file = expand(parse_spec(HASH_BASE.replace("baseline: {}", "baseline: {lr: 3.0e-4}")), "s")
    from_cli = expand(parse_spec(HASH_BASE), "s", Overrides(sets=("agent.lr=0.0003",)))
    assert ids(from_file, "baseline") == ids(from_cli, "baseline")


def test_task_names_agree_with_the_environments() -> None:
    from agents.envs import TASKS
    from varstudy.spec.tasks import PAPER_TASKS

    assert sorted(PAPER_TASKS) == sorted(TASKS)


def test_a_change_to_a_parent_method_reaches_every_method_that_extends_it(spec: Spec) -> None:
    text = spec.text.replace("    ssl_steps: 10_000\n  combined_pp:", "    ssl_steps: 12_000\n  combined_pp:")
    assert text != spec.text
    changed = parse_spec(text)
    for study, method in (("main", "combined"), ("critic-ablation", "avg_actor"), ("sparse", "nz")):
        before = ids(expand(spec, study, Overrides(seeds=1)), method)
        after = ids(expand(changed, study, Overrides(seeds=1)), method)
        assert before and set(before).isdisjoint(after), method
    assert ids(expand(spec, "main", Overrides(seeds=1)), "baseline") == ids(
        expand(changed, "main", Overrides(seeds=1)), "baseline")
    # combined_pp sets ssl_steps itself ("all"), so its runs do not move
    assert ids(expand(spec, "more-tasks", Overrides(seeds=1)), "combined_pp") == ids(
        expand(changed, "more-tasks", Overrides(seeds=1)), "combined_pp")


def test_cpu_studies_share_their_baseline_runs(plans: dict[str, StudyPlan]) -> None:
    lr_ids = {r.run_id for r in plans["lr-cpu"].runs if r.method == "baseline" and r.variant == "lr=0.001"}
    pnorm_ids = {r.run_id for r in plans["pnorm-cpu"].runs if r.method == "baseline"}
    assert len(pnorm_ids) == 3 and pnorm_ids < lr_ids


def test_pixels_cpu_is_the_papers_pixel_agent_with_nothing_narrowed(plans: dict[str, StudyPlan]) -> None:
    """The study compared with the published DrQ-v2 runs: the appendix agent (AgentConfig's defaults)
    but for the declared exploration schedule and precision, 84x84 pixels, frame stack 3, action
    repeat 2, 40,000 frames, an evaluation of 10 episodes every 10,000 frames."""
    import dataclasses

    from agents.config import AgentConfig, EnvConfig, ObsMode

    runs = plans["pixels-cpu"].runs
    assert sorted(r.task for r in runs) == ["cartpole_balance", "cartpole_balance_sparse"]
    for run in runs:
        agent, env, budget = run.config.agent, run.config.env, run.config.budget
        schedule = agent.stddev_schedule
        assert agent == dataclasses.replace(AgentConfig(), stddev_schedule=schedule, precision="auto")
        assert str(schedule) == "linear(1,0.1,100000)"  # the reference's easy-task schedule
        assert (env.obs, env.image_size, env.frame_stack, env.action_repeat) == (ObsMode.pixels, 84, 3, 2)
        assert env == dataclasses.replace(EnvConfig(task=run.task), obs=ObsMode.pixels)
        assert (budget.frames, budget.eval_every_frames, budget.eval_episodes) == (40_000, 10_000, 10)
