"""The columns of the frames the store's loaders return and the analysis reads, defined once.

`Store.load_runs/load_evals/load_eval_means/load_episodes/load_traces` hand out pandas frames with
these columns, in this order (the README's "Querying runs" names them for SQL); `varstudy.analysis`
and the report read the same names. The trace metrics are the fields of agents.records.TraceRecord,
so a metric added to the record is a column everywhere at once (and a migration in the store).
"""

from __future__ import annotations

from agents.records import TRACE_METRICS

RUN_KEY = ("run_id", "method", "variant", "task", "seed")  # what every record frame names its run by
META_COLUMNS = (*RUN_KEY, "init_seed", "data_seed")  # a run's identity, seed streams included
RUN_COLUMNS = ("run_id", "study", *META_COLUMNS[1:], "status", "kind", "random_action_prob", "lr", "obs",
               "frames_done", "config")
EVAL_COLUMNS = (*META_COLUMNS, "frame", "episode", "episode_return", "random_action_prob")
EVAL_MEAN_COLUMNS = (*META_COLUMNS, "frame", "episodes", "mean_return", "random_action_prob")
EPISODE_COLUMNS = (*RUN_KEY, "frame", "step", "episode", "reward", "length")
TRACE_COLUMNS = (*RUN_KEY, "frame", "step", "update_index", *TRACE_METRICS)
STEP_COLUMNS = ("step", "update_index")  # of traces: what load_traces(steps=False) leaves out
