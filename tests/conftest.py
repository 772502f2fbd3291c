"""Shared test setup: rendering backend and Ray defaults for this machine, and the `integration` tier.

`bash scripts/test.sh` runs every test (what CI runs); `bash scripts/test.sh -m "not integration"` is
the edit-test loop, a couple of minutes on two cores. A test is `integration` when it starts Ray (it
asks for a Ray fixture), is marked slow or cluster, or sits in a module below that is all end to end
(subprocess schedulers, a browser, faults injected into a live study). The tests mark themselves here,
in one place, so a new test that asks for `local_ray` lands in the right tier without being told.
"""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")

# Fixtures that start Ray (below).
RAY_FIXTURES = frozenset({"local_ray"})
# Marks that already say "minutes" or "a cluster".
INTEGRATION_MARKS = frozenset({"slow", "cluster"})
# Modules whose every test runs a study end to end: varstudy as a subprocess, Ray started or killed,
# a database locked or taken away under a live scheduler, a browser.
INTEGRATION_MODULES = frozenset({
    "test_faults",
    "test_scheduler_e2e",
    "test_scheduler_cluster",
    "test_ray_startup",
    "test_serve_browser",  # headless Chromium
    "test_report_html",  # headless Chromium
    "test_serve",  # the web view served over HTTP, on a study built per worker
    "test_cli_fuzz",  # every command, bad input by bad input, as a subprocess
    "test_plugin_refusals",  # validate / expand / submit as subprocesses, per broken agent
    "test_report_cli",  # report end to end from a database, every format
    "test_sb3",  # SB3 training runs
    "test_checkpoint_layout",  # training runs and version-1 checkpoints resumed
    "test_bench_reference",  # the reference bench as a subprocess
})
# Single tests of otherwise quick modules, the slowest of the fast tier (`--durations=0` of
# `-m "not integration"`, 2026-12-21): training runs, pixel rendering of every task, a wheel or a
# venv built, a previous version's study, PostgreSQL concurrency, whole-paper expansions and reports.
# A parametrized test is named once, for all its parameters.
INTEGRATION_TESTS = frozenset({
    "test_analysis_intervals.py::test_adastop_decides_on_a_hundred_runs_per_method",
    "test_drqv2.py::test_same_generators_give_identical_updates_and_other_seeds_differ",
    "test_drqv2.py::test_update_matches_the_plain_reference_layout",
    "test_envs.py::test_every_task_builds_resets_and_steps_in_states_mode",
    "test_envs.py::test_fast_render_is_close_to_the_default",
    "test_envs.py::test_reach_duplo_pixels_equal_drqv2s_front_close_observation",
    "test_envs.py::test_the_persistent_camera_follows_composer_recompiles",
    "test_envs.py::test_the_persistent_camera_gives_physics_render_pixels_bit_for_bit",
    "test_kernels.py::test_every_switch_trains_equal_to_rounding_on_both_kernels",
    "test_last_edges.py::test_a_wal_database_a_reader_may_not_write_is_read_by_status_and_sql",
    "test_loop.py::test_evaluate_policy_replaces_actions_with_probability_p",
    "test_loop.py::test_nz_blocks_updates_until_the_first_nonzero_reward",
    "test_loop.py::test_pretrained_encoder_is_copied_into_the_new_run",
    "test_loop.py::test_resume_from_a_checkpoint_continues_bit_for_bit",
    "test_loop.py::test_resume_refuses_a_checkpoint_of_another_config",
    "test_loop.py::test_same_streams_give_identical_records_and_seed_changes_only_the_rest",
    "test_loop.py::test_ssl_and_lr_warmup_count_the_same_agent_steps",
    "test_loop.py::test_tiny_pixel_run_reports_the_expected_records",
    "test_loop.py::test_tiny_states_run_reports_the_expected_records",
    "test_modifications.py::test_each_switch_is_read_in_one_function_as_the_agent_runs",
    "test_modifications.py::test_every_switch_at_once_completes",
    "test_modifications.py::test_penultimate_normalisation_gives_unit_norm_features_and_keeps_the_trunk",
    "test_modifications.py::test_ssl_pair_and_objective_as_the_papers_text_has_them",
    "test_precision.py::test_auto_keeps_the_run_id_and_the_attempt_records_what_trained",
    "test_readme.py::test_every_test_the_fault_matrix_names_exists_with_its_parameters",
    "test_readme.py::test_the_readme_imports_the_repository_curves_and_reproduces_the_paper_table",
    "test_readme.py::test_the_readme_queries_run_on_the_published_curves_too",
    "test_record_rules.py::test_drqv2_records_pass_in_a_run_a_resume_and_a_random_action_evaluation",
    "test_replay.py::test_the_loop_asks_for_adjacent_obs_only_when_ssl_pair_says_so",
    "test_report_against.py::test_the_figure_is_written",
    "test_report_figures.py::test_figures_and_tables_show_methods_by_label",
    "test_report_figures.py::test_grid_population_draws_every_run_wrapped_ten_to_a_block_of_rows",
    "test_report_loads.py::test_every_figure_draws_the_same_from_its_own_rows",
    "test_report_loads.py::test_tables_and_extras_print_the_same",
    "test_report_loads.py::test_the_page_is_the_same_and_reads_each_selection_once",
    "test_report_paper.py::test_every_method_label_reaches_tables_and_the_eval_variance_note_explains_negative_alg",
    "test_run_identity.py::test_a_database_of_the_previous_version_upgrades_and_its_resubmit_trains_nothing",
    "test_run_identity.py::test_a_new_field_at_its_default_changes_no_id_and_no_checkpoint_hash",
    "test_spec_studies.py::test_a_change_to_a_parent_method_reaches_every_method_that_extends_it",
    "test_spec_studies.py::test_every_declared_study_expands_to_the_papers_counts",
    "test_spec_studies.py::test_ideas_has_eleven_methods_on_five_tasks",
    "test_sql_readonly.py::test_ctrl_c_or_a_killed_client_leaves_no_query_running_on_the_server",
    "test_sql_readonly.py::test_ctrl_c_stops_an_endless_query_on_sqlite",
    "test_sql_readonly.py::test_hostile_statements_change_nothing_on_postgresql",
    "test_stop.py::test_an_sb3_agent_stops_at_the_first_true",
    "test_stop.py::test_drqv2_stops_at_the_first_true",
    "test_store_cli.py::test_every_command_that_prints_data_takes_the_same_format_and_db",
    "test_store_contract.py::test_concurrent_claims_never_give_a_run_twice",
    "test_store_contract.py::test_selected_loads_equal_the_subset_of_the_whole_frame",
    "test_store_migrations.py::test_a_wheel_carries_the_migrations_and_migrates_a_new_database",
    "test_store_migrations.py::test_an_editable_install_maps_varstudy_migrations_onto_the_top_level_folder",
    "test_study_labels.py::test_a_study_of_the_previous_version_reports_its_files_labels_until_a_resubmit_stores_them",
    "test_study_labels.py::test_labels_round_trip_through_the_database_and_a_resubmit_replaces_them",
    "test_study_labels.py::test_the_report_and_the_page_keep_the_stored_label_after_the_file_changes",
})


@pytest.fixture(scope="module")
def local_ray() -> Iterator[str]:
    """One local Ray per test module (ray.init and the first task's worker processes cost seconds); its
    GCS address. One per test process was tried and made no full run faster, and one full run with it
    hung in test_stop's Ctrl-C test (2026-12-22, not diagnosed): a module's Ray ends with the module,
    and whatever its tests left running with it. The agents a test names travel with each Job
    (worker.Job.agent_folders), not with the Ray they run on."""
    import ray

    from varstudy.scheduler.ray_setup import RayTarget, connect

    connect(RayTarget(num_cpus=2))
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        module = item.module.__name__.rpartition(".")[2] if getattr(item, "module", None) else ""
        test = f"{module}.py::{getattr(item, 'originalname', item.name)}"
        if (module in INTEGRATION_MODULES or test in INTEGRATION_TESTS
                or RAY_FIXTURES.intersection(getattr(item, "fixturenames", ()))
                or INTEGRATION_MARKS.intersection(mark.name for mark in item.iter_markers())):
            item.add_marker(pytest.mark.integration)
