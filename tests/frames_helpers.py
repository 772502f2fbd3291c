"""Small hand-made frames in the store's loader layout (varstudy.analysis.frames), for the tests."""

from __future__ import annotations

import glob

import pandas as pd

CURVES = "/work/shared/data/drqv2-curves"


def evals_frame(rows: list[tuple]) -> pd.DataFrame:
    """rows of (method, task, seed, frame, [episode returns]) -> a load_evals-shaped frame."""
    out = []
    for method, task, seed, frame, returns in rows:
        for episode, value in enumerate(returns):
            out.append({"run_id": f"{method}-{task}-{seed}", "method": method, "variant": "", "task": task,
                        "seed": seed, "init_seed": seed, "data_seed": seed, "frame": frame,
                        "episode": episode, "episode_return": float(value), "random_action_prob": 0.0})
    return pd.DataFrame(out)


def runs_frame(evals: pd.DataFrame, status: dict[str, str] | None = None,
               extra: list[tuple[str, str, int, str]] = ()) -> pd.DataFrame:
    """The runs frame of an evals frame (all done unless `status` says otherwise) plus `extra` runs
    given as (method, task, seed, status) that have no evaluations."""
    runs = evals.drop_duplicates("run_id")[["run_id", "method", "variant", "task", "seed"]].copy()
    runs["status"] = runs["run_id"].map(lambda r: (status or {}).get(r, "done"))
    more = pd.DataFrame([{"run_id": f"{m}-{t}-{s}", "method": m, "variant": "", "task": t, "seed": s,
                          "status": st} for m, t, s, st in extra])
    runs = pd.concat([runs, more], ignore_index=True) if extra else runs
    return runs.assign(study="s", kind="train", lr=1e-4)


def drqv2_evals() -> pd.DataFrame:
    """The published DrQ-v2 curves as a load_evals frame (one 'episode' holding each evaluation's mean)."""
    parts = [pd.read_csv(path, index_col=0) for path in sorted(glob.glob(f"{CURVES}/*.csv"))]
    data = pd.concat(parts, ignore_index=True)
    return pd.DataFrame({"run_id": data["task"] + "-" + data["seed"].astype(str), "method": "baseline",
                         "variant": "", "task": data["task"], "seed": data["seed"], "frame": data["frame"],
                         "episode": 0, "episode_return": data["episode_reward"],
                         "random_action_prob": 0.0})
