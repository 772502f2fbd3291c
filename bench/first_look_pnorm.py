"""A first look at the paper's claim: at a high learning rate the baseline saturates tanh, both pnorm does not.

Not a test: a small measurement (issue 3's closing note). States-mode walker walk at lr 1e-3,
three seeds each of the baseline and of both_pnorm, a reduced network and budget so that all six
runs fit in ~20 minutes of background CPU. Prints, per run, the final evaluation return and the
mean |tanh(mu)| over training (trace records), and writes bench/results/first_look_pnorm.json.
Run: `python bench/first_look_pnorm.py [--frames 20000]`.

Measured here (20k frames, hidden 256, batch 128, 3 eval episodes; machine heavily shared):
baseline final returns 30.0 / 33.8 / 14.6 with mean |a| 0.989 over training (1.000 at the end:
tanh saturated in every seed); both pnorm 40.9 / 134.5 / 57.0 with mean |a| 0.78-0.81. As the paper
says, at lr 1e-3 the baseline saturates and pnorm does not; the budget is far too short to say
anything about final performance beyond that.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path
from typing import Any

import torch

from agents.config import AgentConfig, Budget, EnvConfig, LinearSchedule, RunConfig, SeedStreams
from agents.loop import train
from agents.records import EvalRecord, TraceRecord


def one_run(method: str, seed: int, frames: int) -> dict[str, Any]:
    agent = AgentConfig(lr=1e-3, normalization="both_pnorm" if method == "both_pnorm" else "none",  # type: ignore[arg-type]
                        hidden_dim=256, batch_size=128, stddev_schedule=LinearSchedule(1.0, 0.1, frames // 4),
                        device="cpu")
    config = RunConfig(agent=agent, env=EnvConfig(task="walker_walk", obs="states"),  # type: ignore[arg-type]
                       budget=Budget(frames=frames, eval_every_frames=frames // 2, eval_episodes=3),
                       seeds=SeedStreams(seed=seed))
    records: list[Any] = []
    summary = train(config, records.append, trace_every_updates=50)
    evals = [r for r in records if isinstance(r, EvalRecord)]
    traces = [r for r in records if isinstance(r, TraceRecord)]
    return {"method": method, "seed": seed, "frames": frames, "outcome": summary.outcome,
            "final_return": statistics.mean(evals[-1].episode_returns) if evals else float("nan"),
            "mean_abs_action": statistics.mean(t.mean_abs_action for t in traces) if traces else float("nan"),
            "last_mean_abs_action": traces[-1].mean_abs_action if traces else float("nan"),
            "wall_seconds": summary.wall_seconds}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20_000)
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = []
    for seed in range(args.seeds):
        for method in ("baseline", "both_pnorm"):
            row = one_run(method, seed, args.frames)
            rows.append(row)
            print(f"{row['method']:10} seed {seed}  final return {row['final_return']:7.1f}  "
                  f"mean|a| {row['mean_abs_action']:.3f} (last {row['last_mean_abs_action']:.3f})  "
                  f"{row['outcome']} in {row['wall_seconds']:.0f}s", flush=True)
    out = Path(__file__).parent / "results" / "first_look_pnorm.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
