"""Small hand-made frames in the store's loader layout (varstudy.analysis.frames), for the tests."""

from __future__ import annotations

import glob

import pandas as pd

from tests import paths

CURVES = str(paths.CURVES)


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


def synthetic_study(
    name: str = "synthetic",
    methods=("baseline", "both_pnorm"),
    tasks=("walker_walk", "hopper_hop"),
    seeds: int = 6,
    eval_frames=(0, 10_000, 20_000, 30_000),
    episodes: int = 4,
    seed: int = 0,
    traces: bool = True,
    pairs: bool = True,
):
    """A small study in the loader layout: learning curves with one failing baseline run per task,
    per-episode eval returns, training episodes, traces (the failing run saturates: |a| ~ 1, tiny
    gradients), runs that share init/data seeds in pairs, and random-action evaluate runs."""
    import numpy as np

    from varstudy.report.study import StudyData

    rng = np.random.default_rng(seed)
    run_rows, eval_parts, episode_parts, trace_parts = [], [], [], []
    frames = np.asarray(eval_frames)
    for method in methods:
        for task in tasks:
            for s in range(seeds):
                run_id = f"{method}-{task}-{s}"
                fails = method == "baseline" and s == seeds - 1
                level = 20.0 if fails else 800.0 + 50 * rng.standard_normal()
                init = s // 2 if pairs else s
                run_rows.append(
                    {
                        "run_id": run_id,
                        "study": name,
                        "method": method,
                        "variant": "",
                        "task": task,
                        "seed": s,
                        "init_seed": init,
                        "data_seed": init,
                        "status": "done",
                        "kind": "train",
                        "random_action_prob": 0.0,
                        "lr": 1e-4,
                        "obs": "states",
                        "frames_done": int(frames[-1]),
                        "config": "{}",
                    }
                )
                curve = level * frames / frames[-1]
                returns = curve[:, None] + 30 * rng.standard_normal((len(frames), episodes))
                eval_parts.append(pd.DataFrame({
                    "run_id": run_id, "method": method, "variant": "", "task": task, "seed": s,
                    "init_seed": init, "data_seed": init, "frame": np.repeat(frames, episodes),
                    "episode": np.tile(np.arange(episodes), len(frames)), "episode_return": returns.ravel(),
                    "random_action_prob": 0.0}))
                train_frames = np.arange(1000, int(frames[-1]) + 1, 1000)
                episode_parts.append(pd.DataFrame({
                    "run_id": run_id, "method": method, "variant": "", "task": task, "seed": s,
                    "frame": train_frames, "step": train_frames // 2, "episode": np.arange(len(train_frames)),
                    "reward": level * train_frames / frames[-1] + rng.standard_normal(len(train_frames)),
                    "length": 1000}))
                if traces:
                    trace_parts.append(_traces(run_id, method, task, s, train_frames, fails, rng))
    runs = pd.DataFrame(run_rows)
    evals = pd.concat(eval_parts, ignore_index=True)
    runs, evals = _with_random_action(runs, evals, name, methods[0], tasks[0], episodes, rng)
    return StudyData(name, runs, evals, pd.concat(episode_parts, ignore_index=True),
                     pd.concat(trace_parts, ignore_index=True) if traces else None)


def _traces(run_id, method, task, seed, frames, fails, rng):
    import numpy as np

    n = len(frames)
    data = {"run_id": run_id, "method": method, "variant": "", "task": task, "seed": seed, "frame": frames,
            "step": frames // 2, "update_index": np.arange(n) * 100}
    data["actor_grad_norm"] = (1e-5 if fails else 0.1) * (1 + 0.1 * rng.random(n))
    data["mean_abs_action"] = np.full(n, 0.99 if fails else 0.5)
    data["actor_weight_norm"] = 10 + np.arange(n) * 0.1
    data["mean_q"] = np.cumsum(rng.standard_normal(n))
    data["q_change"] = np.abs(rng.standard_normal(n))
    data["nonzero_q_target_frac"] = rng.random(n)
    data["nonzero_reward_frac"] = rng.random(n)
    return pd.DataFrame(data)


def _with_random_action(runs, evals, name, method, task, episodes, rng):
    import numpy as np

    extra_runs, extra_evals = [], []
    for p in (0.0, 0.25, 0.5, 1.0):
        for s in range(3):
            run_id = f"eval-{task}-{s}-p{p}"
            extra_runs.append({"run_id": run_id, "study": name, "method": method, "variant": f"p={p}",
                               "task": task, "seed": s, "init_seed": s, "data_seed": s, "status": "done",
                               "kind": "evaluate", "random_action_prob": p, "lr": 1e-4, "obs": "states",
                               "frames_done": 0, "config": "{}"})
            extra_evals.append(
                pd.DataFrame(
                    {
                        "run_id": run_id,
                        "method": method,
                        "variant": f"p={p}",
                        "task": task,
                        "seed": s,
                        "init_seed": s,
                        "data_seed": s,
                        "frame": 30_000,
                        "episode": np.arange(episodes),
                        "episode_return": 800 * (1 - p) + 20 * rng.standard_normal(episodes),
                        "random_action_prob": p,
                    }
                )
            )
    return (pd.concat([runs, pd.DataFrame(extra_runs)], ignore_index=True),
            pd.concat([evals, *extra_evals], ignore_index=True))
