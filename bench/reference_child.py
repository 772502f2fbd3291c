"""The reference side of bench/reference.py: facebookresearch/drqv2's own code, run unchanged.

Run by bench/reference.py with the reference's interpreter (its own venv: hydra-core, omegaconf, ...),
never imported by varstudy. Imports nothing of varstudy or agents. Prints one JSON line.

    python bench/reference_child.py update --reference DIR [--threads 2 --repeats 5 --warmup 3]
    python bench/reference_child.py train --reference DIR [--seed-frames 4000 --learn-frames 400 --workers 2]

`update`: its `DrQV2Agent.update` at batch 256 on pixel observations (9x84x84 uint8, 6 actions, the
shapes of bench/update_speed.py), fed a fixed batch through an iterator as its replay loader would.
`train`: its `train.py` `Workspace` (its hydra config with overrides: the task, CPU, no video, no
tensorboard, the budget, one evaluation episode at frame 0 as our run has) with its own
ReplayBufferStorage and replay loader; only wall-clock stamps are added around its `eval` and its
agent's first `update` (bench/reference.py times the phases from them and the process's own start).

Two stand-ins for this Python and these wheels, nothing of the reference changed: its logger.py imports
torchvision and never uses it (PyPI's torchvision needs the CUDA build of torch), so an empty module
takes that unused import's place; and Python 3.11's `random.seed` refuses the numpy integer its
replay workers seed with, so numpy integers are passed as the int that Python 3.8 hashed them to.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
import types
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def _import_reference(path: Path) -> None:
    sys.path.insert(0, str(path))
    sys.modules.setdefault("torchvision", types.ModuleType("torchvision"))  # logger.py's unused import
    _seed_numpy_integers()
    import warnings

    warnings.filterwarnings("ignore")  # hydra's version_base notice at import of train.py


def _seed_numpy_integers() -> None:
    """Python 3.11's random.seed refuses numpy integers; the reference's replay workers seed it with one
    (`_worker_init_fn`: np.random.get_state()[1][0] + worker_id). Before 3.11 such a seed was hashed,
    and a numpy integer hashes to its value: seeding with int(seed) is what its Python 3.8 did."""
    import random

    import numpy as np

    seed = random.seed

    def seed_as_before(a=None, version=2):  # type: ignore[no-untyped-def]
        return seed(int(a) if isinstance(a, np.integer) else a, version)

    random.seed = seed_as_before  # forked loader workers inherit it


def _agent(action_dim: int):
    import drqv2

    return drqv2.DrQV2Agent(obs_shape=(9, 84, 84), action_shape=(action_dim,), device="cpu", lr=1e-4,
                            feature_dim=50, hidden_dim=1024, critic_target_tau=0.01, num_expl_steps=2000,
                            update_every_steps=2, stddev_schedule="linear(1.0,0.1,100000)", stddev_clip=0.3,
                            use_tb=False)


def time_update(args: argparse.Namespace) -> dict:
    import torch

    torch.manual_seed(0)
    agent = _agent(6)
    g = torch.Generator().manual_seed(0)
    n = 256
    batch = (
        torch.randint(0, 256, (n, 9, 84, 84), generator=g, dtype=torch.uint8),
        torch.rand(n, 6, generator=g) * 2 - 1,
        torch.rand(n, 1, generator=g),
        torch.full((n, 1), 0.99**3),
        torch.randint(0, 256, (n, 9, 84, 84), generator=g, dtype=torch.uint8),
    )

    def batches():
        while True:
            yield batch

    replay = batches()
    times, cpu = [], []
    for i in range(args.warmup + args.repeats):
        start, used = time.perf_counter(), time.process_time()
        agent.update(replay, 10_000)  # an even step: update_every_steps=2 updates on it
        if i >= args.warmup:
            times.append(1000 * (time.perf_counter() - start))
            cpu.append(1000 * (time.process_time() - used))
    return {"ms": statistics.median(times), "ms_all": times, "cpu_ms": statistics.median(cpu),
            "threads": torch.get_num_threads()}


def time_train(args: argparse.Namespace) -> dict:
    import hydra
    import torch
    import train

    frames = args.seed_frames + args.learn_frames
    overrides = [f"task@_global_={args.task}", "device=cpu", "save_video=false", "save_train_video=false",
                 "use_tb=false", f"num_seed_frames={args.seed_frames}", f"num_train_frames={frames}",
                 f"eval_every_frames={10 * frames}", "num_eval_episodes=1", f"seed={args.seed}",
                 f"replay_buffer_num_workers={args.workers}"]
    with hydra.initialize_config_dir(config_dir=str(Path(args.reference) / "cfgs"), version_base=None):
        cfg = hydra.compose(config_name="config", overrides=overrides)
    stamps: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as work:
        os.chdir(work)  # the Workspace writes its buffer and logs under the working directory
        used = time.process_time()
        workspace = train.Workspace(cfg)
        torch.set_num_threads(args.threads)  # after its set_seed_everywhere; before any update
        _stamp_calls(workspace, stamps)
        workspace.train()
        stamps["end"] = time.time()
    return {"frames": frames, "stamps": stamps, "main_process_cpu_s": time.process_time() - used,
            "updates": stamps.pop("updates"), "threads": torch.get_num_threads(),
            "replay_workers": args.workers}


def _stamp_calls(workspace, stamps: dict) -> None:
    """Wall-clock stamps (time.time(), comparable across processes) around the Workspace's eval and the
    agent's first update; nothing else changes."""
    evaluate, update = workspace.eval, workspace.agent.update
    stamps["updates"] = 0

    def timed_eval():
        stamps.setdefault("eval_start", time.time())
        evaluate()
        stamps.setdefault("eval_end", time.time())

    def timed_update(replay_iter, step):
        stamps.setdefault("first_update", time.time())
        metrics = update(replay_iter, step)
        stamps["updates"] += bool(metrics is not None and step % workspace.agent.update_every_steps == 0)
        return metrics

    workspace.eval, workspace.agent.update = timed_eval, timed_update


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=("update", "train"))
    parser.add_argument("--reference", type=Path, required=True)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--task", default="cartpole_balance")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--seed-frames", type=int, default=4000)
    parser.add_argument("--learn-frames", type=int, default=400)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    _import_reference(args.reference)
    import torch

    torch.set_num_threads(args.threads)
    result = time_update(args) if args.what == "update" else time_train(args)
    print(json.dumps({"impl": "reference", "what": args.what, "torch": torch.__version__, **result}))


if __name__ == "__main__":
    main()
