"""Starting or joining Ray for a study: local on loopback by default, a cluster by `--address`.

Loopback (127.0.0.2) is the product's default for a local run: nothing listens on a public
interface and the machine's other Ray users (a second engineer, CI) do not collide with ours.
`address` joins a cluster started with `ray start --head` (e.g. docker/compose.yaml); then the
cluster's resources decide parallelism and `num_cpus` is ignored.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from agents.plugin import PATH_VARIABLE

LOCAL_NODE_IP = "127.0.0.2"


@dataclass(frozen=True, slots=True)
class RayTarget:
    """Where runs execute."""

    address: str | None = None  # None: start a local instance; "auto" or "HOST:PORT": join a cluster
    num_cpus: int | None = None  # local only: CPUs Ray may use (default: all of the machine's)
    num_gpus: int | None = None  # local only


def set_worker_environment() -> None:
    """Environment every Ray worker inherits: no usage stats, software EGL unless told otherwise."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    os.environ.setdefault("MUJOCO_GL", "egl")


def agent_path() -> str:
    """Where workers look for `module:function` agents (agents/plugin.py): $VARSTUDY_AGENT_PATH and this
    process's working directory, so a user's file beside experiments.yaml is found on local Ray."""
    parts = [p for p in os.environ.get(PATH_VARIABLE, "").split(os.pathsep) if p]
    return os.pathsep.join(dict.fromkeys([*parts, os.getcwd()]))


def connect(target: RayTarget) -> bool:
    """Connect this process to Ray; False when it already was (a caller's Ray is left alone at the end)."""
    import ray

    set_worker_environment()
    if ray.is_initialized():
        return False
    runtime_env = {"env_vars": {"MUJOCO_GL": os.environ["MUJOCO_GL"], "RAY_USAGE_STATS_ENABLED": "0",
                                PATH_VARIABLE: agent_path()}}
    if target.address is None:
        ray.init(_node_ip_address=LOCAL_NODE_IP, include_dashboard=False, num_cpus=target.num_cpus,
                 num_gpus=target.num_gpus, log_to_driver=False, runtime_env=runtime_env)
        return True
    host = target.address.rsplit(":", 1)[0]
    # a loopback cluster (tests, one machine): this driver's node is the head's loopback address
    node_ip = host if host.startswith("127.") else None
    ray.init(address=target.address, log_to_driver=False, runtime_env=runtime_env, _node_ip_address=node_ip)
    return True


def disconnect(connected: bool) -> None:
    """Undo `connect`: a local instance stops, a joined cluster keeps running (we only detach)."""
    import ray

    if connected and ray.is_initialized():
        ray.shutdown()
