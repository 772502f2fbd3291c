"""Which precision a run trains in: the config's `precision` resolved against the machine.

`fp32` (the default, the reference's precision) means the same on every machine. `bf16` autocasts
the networks to bfloat16: faster where the CPU computes it natively (AMX), no faster than fp32 where
it is emulated (bench/README.md holds the figures), so an explicit bf16 there warns once per process.
`auto` picks bf16 only where the device computes it natively (a CPU with AMX-BF16 or AVX512-BF16; a
CUDA GPU of compute capability >= 8.0) and fp32 elsewhere. The config keeps what it says (`auto`),
so the run's content hash does not depend on the machine; the attempt records the resolved value.

`Capabilities` is a plain record of what the machine offers, so `resolve_precision` is a pure
function of it (tested with made-up machines); `detect_capabilities` fills it from torch's cpuinfo
(`torch.cpu.get_capabilities`, else /proc/cpuinfo's flags) and `torch.cuda`.
"""

from __future__ import annotations

import platform
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

CUDA_BF16_CAPABILITY = (8, 0)  # Ampere and later: bf16 tensor cores
_warned: set[str] = set()


@dataclass(frozen=True, slots=True)
class Capabilities:
    """What one device offers for bf16 (and, for benchmark headers, what the CPU is)."""

    device: str  # "cpu" | "cuda"
    cpu_model: str
    amx_bf16: bool
    avx512f: bool
    avx512_bf16: bool
    threads: int  # torch's intra-op threads
    cuda_name: str | None = None
    cuda_capability: tuple[int, int] | None = None

    @property
    def native_bf16(self) -> bool:
        if self.device == "cuda":
            return self.cuda_capability is not None and self.cuda_capability >= CUDA_BF16_CAPABILITY
        return self.amx_bf16 or self.avx512_bf16

    def describe(self) -> str:
        """One line for a benchmark's header: the CPU (and GPU) and its bf16 support."""
        def flag(on: bool) -> str:
            return "yes" if on else "no"

        line = (f"CPU {self.cpu_model}: AMX-BF16 {flag(self.amx_bf16)}, AVX-512 {flag(self.avx512f)}, "
                f"AVX512-BF16 {flag(self.avx512_bf16)}, {self.threads} torch thread(s)")
        if self.cuda_name is not None:
            line += f"; GPU {self.cuda_name} (compute capability {self.cuda_capability})"
        return line

    def as_dict(self) -> dict[str, object]:
        return {**asdict(self), "native_bf16": self.native_bf16}


def proc_cpu_flags(path: Path = Path("/proc/cpuinfo")) -> set[str] | None:
    """The flags of the first CPU in /proc/cpuinfo (None where there is no such file)."""
    try:
        text = path.read_text()
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def _cpu_features() -> tuple[bool, bool, bool]:
    """(amx_bf16, avx512f, avx512_bf16) from torch's cpuinfo, else from /proc/cpuinfo's flags."""
    get = getattr(torch.cpu, "get_capabilities", None)
    if get is not None:
        caps = get()
        return bool(caps.get("amx_bf16")), bool(caps.get("avx512_f")), bool(caps.get("avx512_bf16"))
    flags = proc_cpu_flags() or set()
    return "amx_bf16" in flags, "avx512f" in flags, "avx512_bf16" in flags


def detect_capabilities(device: torch.device | str = "cpu") -> Capabilities:
    """This machine's capabilities for `device` (a CUDA device adds its name and compute capability)."""
    device = torch.device(device)
    amx, avx512, avx512_bf16 = _cpu_features()
    name = capability = None
    if device.type == "cuda":
        index = device.index if device.index is not None else torch.cuda.current_device()
        name = torch.cuda.get_device_name(index)
        capability = tuple(torch.cuda.get_device_capability(index))
    return Capabilities(device.type, _cpu_model(), amx, avx512, avx512_bf16, torch.get_num_threads(), name,
                        capability)  # type: ignore[arg-type]


def resolve_precision(requested: str, capabilities: Capabilities) -> tuple[str, str | None]:
    """(the precision to train in, a warning or None). Pure: a function of the capability record."""
    if requested == "fp32":
        return "fp32", None
    native = capabilities.native_bf16
    if requested == "auto":
        return ("bf16" if native else "fp32"), None
    if requested != "bf16":
        raise ValueError(f"precision: expected fp32, bf16 or auto, found {requested!r}")
    if native:
        return "bf16", None
    where = (
        f"GPU {capabilities.cuda_name} (compute capability {capabilities.cuda_capability} < 8.0)"
        if capabilities.device == "cuda"
        else f"CPU {capabilities.cpu_model} (no AMX-BF16 or AVX512-BF16)"
    )
    return "bf16", (f"precision bf16 on a {where}: bf16 is emulated there and no faster than fp32; "
                    "precision auto would pick fp32")


def training_precision(requested: str, device: torch.device | str) -> str:
    """The precision a run on `device` trains in; an explicit bf16 without native support warns once
    per process (the worker's log shows it; the attempt row records the result either way)."""
    if requested == "fp32":  # the default: nothing to detect
        return "fp32"
    precision, warning = resolve_precision(requested, detect_capabilities(device))
    if warning is not None and warning not in _warned:
        _warned.add(warning)
        warnings.warn(warning, RuntimeWarning, stacklevel=2)
    return precision
