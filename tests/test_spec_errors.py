"""Every mistake in an experiments file gets one message naming file:line:col, the key, and a fix."""

import pytest

from varstudy.spec import Overrides, SpecError, expand, parse_spec

BASE = """\
version: 1
defaults:
  env: {obs: states}
  agent: {num_seed_frames: 1000, hidden_dim: 32}
  budget: {frames: 2000, eval_every_frames: 1000, eval_episodes: 1}
methods:
  baseline: {}
  both_pnorm: {normalization: both_pnorm}
  pretrain: {encoder_init: pretrained}
tasks:
  two: [walker_walk, hopper_hop]
studies:
  verify:
    methods: [baseline]
    tasks: two
    seeds: 2
  ideas:
    methods: [baseline, both_pnorm]
    tasks: two
    seeds: 2
"""


def error_of(text: str) -> SpecError:
    with pytest.raises(SpecError) as info:
        parse_spec(text, "experiments.yaml")
    return info.value


def edit(old: str, new: str) -> str:
    assert old in BASE
    return BASE.replace(old, new, 1)


def test_the_base_file_is_valid() -> None:
    spec = parse_spec(BASE, "experiments.yaml")
    assert len(expand(spec, "ideas").runs) == 2 * 2 * 2


def test_unknown_method_in_a_study_is_named_with_position_and_suggestion() -> None:
    error = error_of(edit("methods: [baseline, both_pnorm]", "methods: [baseline, both_pnrom]"))
    assert str(error) == ("unknown method 'both_pnrom' in study 'ideas' (experiments.yaml:18:25); "
                          "did you mean 'both_pnorm'?")
    assert (error.key_path, error.found, error.suggestion) == (
        "studies.ideas.methods[1]",
        "both_pnrom",
        "both_pnorm",
    )


@pytest.mark.parametrize(
    ("old", "new", "message", "line"),
    [
        (
            "studies:",
            "studis:",
            "unknown key 'studis' at the top level; expected one of version, defaults, methods, "
            "tasks, studies (experiments.yaml:12:1); did you mean 'studies'?",
            12,
        ),
        ("  agent: {num", "  agnet: {num", "unknown key 'agnet' in 'defaults'", 4),
        (
            "budget: {frames: 2000,",
            "budget: {frame: 2000,",
            "unknown budget field 'frame' in 'defaults.budget'",
            5,
        ),
        (
            "both_pnorm: {normalization",
            "both_pnorm: {normalisation",
            "unknown agent field 'normalisation' in method "
            "'both_pnorm' (experiments.yaml:8:16); did you mean 'normalization'?",
            8,
        ),
        ("    seeds: 2\n  ideas", "    seed: 2\n  ideas", "unknown key 'seed' in 'studies.verify'", 16),
        ("env: {obs: states}", "env: {obs: states, task: walker_walk}", "env.task: tasks are chosen", 3),
    ],
)
def test_unknown_keys_at_every_level(old: str, new: str, message: str, line: int) -> None:
    error = error_of(edit(old, new))
    assert message in str(error)
    assert error.line == line


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        (
            "    seeds: 2\n  ideas",
            "    seeds: ten\n  ideas",
            "studies.verify.seeds: expected a number of seeds, "
            "{start, count} or a list of seeds, found 'ten' (string) (experiments.yaml:16:12)",
        ),
        (
            "hidden_dim: 32}",
            "hidden_dim: 32.5}",
            "defaults.agent.hidden_dim: expected an integer, found 32.5 (number)",
        ),
        (
            "{obs: states}",
            "{obs: states, fast_render: yes}",
            "defaults.env.fast_render: expected a boolean (true/false), found 'yes' (string)",
        ),
        (
            "{normalization: both_pnorm}",
            "{normalization: both_pnrom}",
            "methods.both_pnorm.normalization: expected one of none, actor_pnorm",
        ),
        (
            "tasks: two\n    seeds: 2\n  ideas",
            "tasks: {a: 1}\n    seeds: 2\n  ideas",
            "studies.verify.tasks: expected a task name or a non-empty list of them, found a mapping",
        ),
        (
            "{normalization: both_pnorm}",
            "{normalization: both_pnorm, ssl_steps: 5, ssl_pair: adjacnt}",
            "methods.both_pnorm.ssl_pair: expected one of 'nstep', 'adjacent', found 'adjacnt' (string) "
            "(experiments.yaml:8:67); did you mean 'adjacent'?",
        ),
        (
            "{normalization: both_pnorm}",
            "{normalization: both_pnorm, ssl_steps: 5, ssl_objective: sqare}",
            "methods.both_pnorm.ssl_objective: expected one of 'cosine', 'square', found 'sqare' (string)",
        ),
        (
            "{normalization: both_pnorm}",
            "{normalization: both_pnorm, ssl_objective: square}",
            "methods.both_pnorm.ssl_objective: only meaningful with the self-supervised loss on "
            "(ssl_steps > 0) (in study 'ideas') (experiments.yaml:8:43)",
        ),
        ("methods:\n  baseline", "methods: [baseline]\nx:\n  baseline", "unknown key 'x' at the top level"),
        ("version: 1", "version: 2", "version: this varstudy reads version 1, found 2"),
    ],
)
def test_wrong_types_say_what_was_expected_and_found(old: str, new: str, message: str) -> None:
    assert message in str(error_of(edit(old, new)))


def test_enum_typo_gets_a_suggestion() -> None:
    error = error_of(edit("{normalization: both_pnorm}", "{normalization: both_pnrom}"))
    assert error.suggestion == "both_pnorm" and error.line == 8


@pytest.mark.parametrize(
    ("old", "new", "message", "line"),
    [
        (
            "both_pnorm: {normalization: both_pnorm}",
            "both_pnorm: {normalization: both_pnorm, lr: -1}",
            "methods.both_pnorm.lr: expected a positive number, found -1.0 (in study 'ideas')",
            8,
        ),
        (
            "agent: {num_seed_frames",
            "agent: {lr: 0, num_seed_frames",
            "defaults.agent.lr: expected a positive number, found 0",
            4,
        ),
        (
            "    seeds: 2\n  ideas",
            "    seeds: {start: -1, count: 2}\n  ideas",
            "studies.verify.seeds.start: seeds must be non-negative, found -1",
            16,
        ),
        (
            "    seeds: 2\n  ideas",
            "    seeds: [0, -3]\n  ideas",
            "studies.verify.seeds[1]: seeds must be non-negative",
            16,
        ),
        (
            "budget: {frames: 2000,",
            "budget: {frames: 500,",
            "defaults.budget.frames: 500 is below agent.num_seed_frames "
            "(1000); the run would never update (in study 'verify') (experiments.yaml:5:12)",
            5,
        ),
        (
            "eval_episodes: 1}",
            "eval_episodes: 0}",
            "defaults.budget.eval_episodes: expected a positive number",
            5,
        ),
    ],
)
def test_out_of_range_values_reuse_the_config_messages_with_a_position(old: str, new: str, message: str,
                                                                      line: int) -> None:
    error = error_of(edit(old, new))
    assert message in str(error)
    assert error.line == line


def test_a_study_budget_below_the_seed_frames_points_at_the_study() -> None:
    error = error_of(edit("    seeds: 2\n  ideas", "    seeds: 2\n    budget: {frames: 800}\n  ideas"))
    assert str(error).startswith("studies.verify.budget.frames: 800 is below agent.num_seed_frames (1000)")
    assert error.line == 17


def test_unknown_task_and_group_names_get_suggestions() -> None:
    error = error_of(edit("two: [walker_walk, hopper_hop]", "two: [walker_wlak, hopper_hop]"))
    assert str(error) == "unknown task 'walker_wlak' (experiments.yaml:11:9); did you mean 'walker_walk'?"
    error = error_of(edit("    tasks: two\n    seeds: 2\n  ideas", "    tasks: tow\n    seeds: 2\n  ideas"))
    assert error.suggestion == "two" and error.line == 15


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        (
            "  ideas:\n    methods: [baseline, both_pnorm]",
            "  verify:\n    methods: [baseline, both_pnorm]",
            "duplicate key 'verify' in 'studies' (first written at line 13)",
        ),
        (
            "  both_pnorm: {normalization: both_pnorm}",
            "  baseline: {normalization: both_pnorm}",
            "duplicate key 'baseline' in 'methods'",
        ),
        (
            "[baseline, both_pnorm]",
            "[baseline, both_pnorm, baseline]",
            "method 'baseline' is listed twice in study 'ideas'",
        ),
        (
            "two: [walker_walk, hopper_hop]",
            "two: [walker_walk]\n  walker_walk: [hopper_hop]",
            "task group 'walker_walk' has the name of a task",
        ),
        ("    seeds: 2\n  ideas", "    seeds: [1, 1]\n  ideas", "seed '1' is listed twice in study 'verify'"),
    ],
)
def test_duplicate_names(old: str, new: str, message: str) -> None:
    assert message in str(error_of(edit(old, new)))


def test_empty_expansions_are_errors() -> None:
    error = error_of(edit("methods: [baseline, both_pnorm]", "methods: []"))
    assert "studies.ideas.methods: the list of methods is empty, so it would expand to no runs" in str(error)
    error = error_of(edit("two: [walker_walk, hopper_hop]", "two: []"))
    assert "tasks.two: the list of tasks is empty" in str(error)
    assert "seeds: expected a positive number of seeds, found 0" in str(
        error_of(edit("    seeds: 2\n  ideas", "    seeds: 0\n  ideas")))


def test_dependencies_on_missing_studies_methods_and_runs() -> None:
    pretrain = (
        "  ideas:\n    pretrained_encoder: {study: verfy, method: baseline, seed: 0}\n"
        "    methods: [baseline, pretrain]"
    )
    error = error_of(edit("  ideas:\n    methods: [baseline, both_pnorm]", pretrain))
    assert str(error) == (
        "unknown study 'verfy' in studies.ideas.pretrained_encoder (experiments.yaml:18:33); "
        "did you mean 'verify'?"
    )
    error = error_of(
        edit(
            "  ideas:\n    methods: [baseline, both_pnorm]",
            pretrain.replace("verfy, method: baseline", "verify, method: basline"),
        )
    )
    assert "unknown method 'basline' in studies.ideas.pretrained_encoder" in str(error)
    assert error.suggestion == "baseline"
    error = error_of(edit("  ideas:\n    methods: [baseline, both_pnorm]", pretrain.replace("verfy", "verify")
                          .replace("seed: 0", "seed: 7")))
    assert "study 'verify' has no 'baseline' run of task 'walker_walk' with seed 7" in str(error)
    error = error_of(edit("methods: [baseline, both_pnorm]", "methods: [baseline, pretrain]"))
    assert (
        "method 'pretrain' starts from a pretrained encoder, but study 'ideas' has no `pretrained_encoder"
        in str(error)
    )


def test_evaluate_studies_need_a_source_and_cycles_are_found() -> None:
    evaluate = "  probe:\n    kind: evaluate\n    tasks: two\n    seeds: 2\n"
    assert "has kind evaluate but no `source`" in str(error_of(BASE + evaluate))
    assert "unknown study 'idea' in studies.probe.source" in str(
        error_of(BASE + evaluate + "    source: {study: idea, method: baseline}\n"))
    cycle = ("    source: {study: loop, method: pretrain}\n  loop:\n    methods: [pretrain]\n    tasks: two\n"
             "    seeds: 2\n    pretrained_encoder: {study: probe, method: baseline, seed: 0}\n")
    assert "studies depend on each other in a cycle: probe -> loop -> probe" in str(
        error_of(BASE + evaluate + cycle)
    )


def test_method_extends_unknown_or_cyclic() -> None:
    assert "method 'both_pnorm' extends unknown method 'basline'" in str(
        error_of(edit("{normalization: both_pnorm}", "{extends: basline}")))
    cyclic = edit("baseline: {}", "baseline: {extends: pretrain}").replace(
        "pretrain: {encoder_init: pretrained}", "pretrain: {extends: baseline}")
    assert "methods extend each other in a cycle: baseline -> pretrain -> baseline" in str(error_of(cyclic))


def test_seed_streams_and_sweeps_are_checked() -> None:
    streams = "    seed_streams:\n      - {init_seed: 0, data_seed: 0, seeds: [5, 5]}\n"
    error = error_of(edit("    seeds: 2\n  ideas", streams + "  ideas"))
    assert "seed streams (0, 0, 5) appear twice" in str(error) and error.line == 17
    sweep = "    sweep: {agent.lr: [1.0e-4, 0.0001]}\n"
    assert "value 0.0001 is listed twice" in str(error_of(BASE + sweep))
    assert "unknown sweep key 'agent.lrr'" in str(error_of(BASE + "    sweep: {agent.lrr: [1]}\n"))
    assert "give exactly one of `seeds` and `seed_streams`" in str(error_of(BASE + streams))


def test_command_line_overrides_are_checked() -> None:
    spec = parse_spec(BASE, "experiments.yaml")
    cases = [
        (
            Overrides(sets=("agent.lrr=3e-4",)),
            "--set: unknown key 'agent.lrr' (--set agent.lrr=3e-4); did you mean 'agent.lr'?",
        ),
        (
            Overrides(sets=("agent.lr=-1",)),
            "agent.lr: expected a positive number, found -1.0 (in study 'ideas') (--set agent.lr=-1)",
        ),
        (Overrides(sets=("budget.frames=ten",)), "budget.frames: expected an integer, found 'ten' (string)"),
        (Overrides(sets=("budget.frames",)), "expected key=value"),
        (Overrides(sets=("env.task=cheetah_run",)), "tasks are chosen by the study"),
        (
            Overrides(obs="stats"),
            "env.obs: expected one of pixels, states, found 'stats' (string) (--obs stats); "
            "did you mean 'states'?",
        ),
        (Overrides(seeds=0), "--seeds: expected a positive integer, found 0"),
    ]
    for overrides, message in cases:
        with pytest.raises(SpecError) as info:
            expand(spec, "ideas", overrides)
        assert message in str(info.value), (overrides, str(info.value))


def test_one_run_reached_under_two_names_is_an_error() -> None:
    text = (
        edit(
            "  pretrain: {encoder_init: pretrained}",
            "  pretrain: {encoder_init: pretrained}\n  pnorm_again: {normalization: both_pnorm}",
        )
        + "  copy:\n    methods: [pnorm_again]\n    tasks: two\n    seeds: 1\n"
    )
    error = error_of(text)
    assert str(error).startswith(
        "study 'copy' labels a run 'pnorm_again' that study 'ideas' labels 'both_pnorm'"
    )
    assert error.line == 22


def test_sweep_variants_name_only_values_that_differ_from_the_unswept_run() -> None:
    text = BASE + "    sweep: {agent.lr: [1.0e-4, 1.0e-3]}\n"
    runs = expand(parse_spec(text), "ideas").runs
    assert sorted({r.variant for r in runs}) == ["", "lr=0.001"]
    assert {r.run_id for r in runs if r.variant == ""} == set(expand(parse_spec(BASE), "ideas").run_ids)
    collapsed = expand(parse_spec(text), "ideas", Overrides(sets=("agent.lr=3e-4",)))
    assert len(collapsed.runs) == 8 and {r.variant for r in collapsed.runs} == {""}  # the command line wins


@pytest.mark.parametrize(
    ("extra", "message", "suggestion"),
    [
        (
            "    blocks:\n      - {methods: [baseline], tasks: two, seed: 1}\n",
            "unknown key 'seed' in 'studies.ideas.blocks[0]'",
            "seeds",
        ),
        (
            "    run: {trace_every_update: 5}\n",
            "unknown key 'trace_every_update' in 'studies.ideas.run'",
            "trace_every_updates",
        ),
        (
            "    pretrained_encoder: {study: verify, method: baseline, seed: 0, chekpoint: final}\n",
            "unknown key 'chekpoint' in 'studies.ideas.pretrained_encoder'",
            "checkpoint",
        ),
        (
            "    budget: {frames: 2000, eval_episode: 1}\n",
            "unknown budget field 'eval_episode' in 'studies.ideas.budget'",
            "eval_episodes",
        ),
        (
            "    kind: evalute\n",
            "studies.ideas.kind: expected train or evaluate, found 'evalute' (string)",
            "evaluate",
        ),
    ],
)
def test_unknown_keys_inside_studies(extra: str, message: str, suggestion: str) -> None:
    error = error_of(BASE + extra)
    assert message in str(error)
    assert error.suggestion == suggestion


def test_unknown_keys_in_seed_ranges_and_streams() -> None:
    error = error_of(edit("    seeds: 2\n  ideas", "    seeds: {start: 0, cuont: 2}\n  ideas"))
    assert "unknown key 'cuont' in 'studies.verify.seeds'" in str(error) and error.suggestion == "count"
    streams = "    seed_streams:\n      - {init_seed: 0, data_sed: 0, seeds: [1]}\n"
    error = error_of(edit("    seeds: 2\n  ideas", streams + "  ideas"))
    assert (
        "unknown key 'data_sed' in 'studies.verify.seed_streams[0]'" in str(error)
        and error.suggestion == "data_seed"
    )


def test_one_run_reached_twice_within_a_study_under_two_names() -> None:
    text = edit(
        "  pretrain: {encoder_init: pretrained}",
        "  pretrain: {encoder_init: pretrained}\n  pnorm_again: {normalization: both_pnorm}",
    ).replace("[baseline, both_pnorm]", "[baseline, both_pnorm, pnorm_again]")
    assert "study 'ideas' reaches one run as 'both_pnorm' and as 'pnorm_again'" in str(error_of(text))


def test_the_old_lr_warmup_name_says_it_was_renamed_and_why() -> None:
    error = error_of(
        edit("both_pnorm: {normalization: both_pnorm}", "both_pnorm: {lr_warmup_updates: 10000}")
    )
    assert str(error).startswith(
        "methods.both_pnorm.lr_warmup_updates: renamed to lr_warmup_steps, now counted in "
        "agent steps like ssl_steps"
    )
    assert error.line == 8
    error = error_of(edit("hidden_dim: 32}", "hidden_dim: 32, lr_warmup_updates: 0}"))
    assert "defaults.agent.lr_warmup_updates: renamed to lr_warmup_steps" in str(error)
    with pytest.raises(SpecError, match=r"--set agent.lr_warmup_updates: renamed to agent.lr_warmup_steps"):
        expand(parse_spec(BASE), "ideas", Overrides(sets=("agent.lr_warmup_updates=100",)))


# --- caps and sane ranges (limits.py, agents.config.LIMITS): positioned, before anything is built ---
@pytest.mark.parametrize(
    ("old", "new", "message", "line", "column"),
    [
        (
            "hidden_dim: 32}",
            "hidden_dim: 10000000000}",
            "defaults.agent.hidden_dim: expected a value in [1, 65,536], found 10,000,000,000",
            4,
            46,
        ),
        (
            "frames: 2000,",
            "frames: 1e100,",
            "defaults.budget.frames: expected a value in [1, 2,000,000,000], found 1e+100",
            5,
            20,
        ),
        (
            "env: {obs: states}",
            "env: {obs: states, image_size: 4096}",
            "defaults.env.image_size: expected a value in [1, 1,024], found 4,096",
            3,
            34,
        ),
    ],
)
def test_values_outside_their_sane_range_name_key_position_range_and_value(old: str, new: str, message: str,
                                                                          line: int, column: int) -> None:
    error = error_of(edit(old, new))
    assert str(error).startswith(message) and (error.line, error.column) == (line, column), str(error)


def test_a_huge_integer_literal_is_refused_at_its_position_not_by_python() -> None:
    error = error_of(edit("frames: 2000,", "frames: 1" + "0" * 5000 + ","))
    assert "defaults.budget.frames: a number of 5,001 characters (at most 30 digits)" in str(error)
    assert (error.line, error.column) == (5, 20)


def test_a_study_over_the_run_cap_is_refused_before_its_runs_are_built() -> None:
    error = error_of(
        edit("    tasks: two\n    seeds: 2\n  ideas", "    tasks: two\n    seeds: 1000000000000\n  ideas")
    )
    assert "study 'verify' expands to more than 50,000 runs" in str(error) and "--max-runs" in str(error)
    spec = parse_spec(BASE, "experiments.yaml")
    assert len(expand(spec, "ideas", max_runs=8).runs) == 8
    with pytest.raises(SpecError, match="study 'ideas' expands to more than 7 runs"):
        expand(spec, "ideas", max_runs=7)
    with pytest.raises(SpecError, match="more than 8 runs"):
        expand(spec, "ideas", Overrides(seeds=3), max_runs=8)


@pytest.mark.parametrize(
    ("text", "message", "line"),
    [
        ("version: 1\nmethods: " + "[" * 100 + "]" * 100 + "\n", "nested more than 32 levels deep", 2),
        (
            "version: 1\nmethods:\n" + "".join("  " * (i + 1) + f"k{i}:\n" for i in range(40)),
            "nested more than 32",
            33,
        ),
        ("a: &a [x, x, x]\nb: &b [*a, *a, *a]\nc: [*b, *b, *b]\n", "anchor '&a' is not allowed", 1),
        (
            "version: 1\nmethods: !!python/object/apply:os.system [echo]\n",
            "tag '!!python/object/apply:os.system'",
            2,
        ),
    ],
)
def test_hostile_yaml_is_refused_with_a_position(text: str, message: str, line: int) -> None:
    error = error_of(text)
    assert message in str(error) and error.line == line, str(error)


def test_seeds_and_schedules_that_no_run_could_use() -> None:
    error = error_of(
        edit("    tasks: two\n    seeds: 2\n  ideas", "    tasks: two\n    seeds: [4294967296]\n  ideas")
    )
    assert "studies.verify.seeds[0]: expected a seed in [0, 2,147,483,647], found 4294967296" in str(error)
    error = error_of(edit("    seeds: 2\n  ideas", "    seeds: {start: 2147483647, count: 2}\n  ideas"))
    assert "pass the largest seed, 2,147,483,647" in str(error)
    for schedule, message in (("linear(1,0.1,1e400)", "expected finite numbers"),
                              ("linear(1,0.1,0)", "steps: expected a value in [1, 2,000,000,000], found 0")):
        error = error_of(
            edit(
                "{normalization: both_pnorm}", f"{{normalization: both_pnorm, stddev_schedule: '{schedule}'}}"
            )
        )
        assert message in str(error) and error.line == 8, str(error)


@pytest.mark.parametrize(("data", "message", "line", "column"), [
    (b"version: 1\nmethods:\n  a: {}\x00\n", "a NUL byte", 3, 8),
    ("version: 1\nmethods:\n  caf\u00e9: {}\n".encode("latin-1"), "not UTF-8: byte 0xe9", 3, 6),
])
def test_binary_and_non_utf8_files_are_positioned(
    tmp_path, data: bytes, message: str, line: int, column: int
) -> None:
    from varstudy.spec import load_spec

    path = tmp_path / "x.yaml"
    path.write_bytes(data)
    with pytest.raises(SpecError) as info:
        load_spec(path)
    assert message in str(info.value) and (info.value.line, info.value.column) == (line, column), str(
        info.value
    )


def test_dev_zero_and_big_files_end_at_once_at_the_size_cap(tmp_path) -> None:
    import time

    from varstudy.spec import load_spec
    from varstudy.spec.limits import MAX_FILE_BYTES

    start = time.perf_counter()
    with pytest.raises(SpecError, match="more than 1,048,576 bytes, over the cap"):
        load_spec("/dev/zero")
    big = tmp_path / "big.yaml"
    big.write_text("#" * (MAX_FILE_BYTES + 1))
    with pytest.raises(SpecError, match="1,048,577 bytes, over the cap of 1,048,576"):
        load_spec(big)
    assert time.perf_counter() - start < 30  # a hang or a read of /dev/zero to the end would not return
