"""precision: fp32 by default, bf16 on request, auto = bf16 only where the device computes it natively;
every attempt records what trained it, and the run's id does not depend on the machine."""

from __future__ import annotations

import json
import warnings

import pytest
import torch

from agents import precision
from agents.precision import (
    Capabilities,
    detect_capabilities,
    proc_cpu_flags,
    resolve_precision,
    training_precision,
)
from agents.settings import RunSettings
from tests.agent_helpers import make_agent
from tests.scheduler_support import rows, tiny_spec
from varstudy.scheduler.dispatch import attempt_row
from varstudy.store import Store
from varstudy.worker import Finished, Job, RecordBatch, Started, stream_attempt


def cpu(amx: bool = False, avx512: bool = True, avx512_bf16: bool = False) -> Capabilities:
    return Capabilities("cpu", "Test Xeon", amx, avx512, avx512_bf16, 2)


def gpu(capability: tuple[int, int]) -> Capabilities:
    return Capabilities("cuda", "Test Xeon", False, False, False, 2, "Test GPU", capability)


@pytest.mark.parametrize(("caps", "requested", "expected", "warns"), [
    (cpu(amx=True), "auto", "bf16", False),            # Sapphire Rapids and later: AMX
    (cpu(avx512_bf16=True), "auto", "bf16", False),    # Cooper Lake, Zen 4: AVX512-BF16
    (cpu(), "auto", "fp32", False),                    # AVX-512 without bf16 (the 1.06x machine)
    (cpu(avx512=False), "auto", "fp32", False),
    (cpu(), "bf16", "bf16", True),                     # explicit: honoured, with a warning
    (cpu(amx=True), "bf16", "bf16", False),
    (cpu(amx=True), "fp32", "fp32", False),            # the default never changes
    (gpu((8, 0)), "auto", "bf16", False),              # A100
    (gpu((9, 0)), "auto", "bf16", False),              # H100
    (gpu((7, 5)), "auto", "fp32", False),              # T4
    (gpu((7, 0)), "bf16", "bf16", True),               # V100
    (Capabilities("cuda", "x", True, True, True, 2, "T4", (7, 5)), "auto", "fp32", False),  # the GPU decides
])
def test_resolution_is_a_function_of_the_capabilities(caps, requested, expected, warns) -> None:
    chosen, warning = resolve_precision(requested, caps)
    assert chosen == expected
    assert (warning is not None) == warns
    if warns:
        assert "no faster than fp32" in warning and "precision auto would pick fp32" in warning


def test_an_unknown_precision_is_refused() -> None:
    with pytest.raises(ValueError, match="precision: expected fp32, bf16 or auto, found 'fp16'"):
        resolve_precision("fp16", cpu())


def test_this_machine_agrees_with_proc_cpuinfo() -> None:
    flags = proc_cpu_flags()
    if flags is None:
        pytest.skip("no /proc/cpuinfo")
    caps = detect_capabilities("cpu")
    assert (caps.amx_bf16, caps.avx512f, caps.avx512_bf16) == ("amx_bf16" in flags, "avx512f" in flags,
                                                               "avx512_bf16" in flags)
    native = "amx_bf16" in flags or "avx512_bf16" in flags
    assert resolve_precision("auto", caps) == ("bf16" if native else "fp32", None)
    assert caps.threads == torch.get_num_threads() and caps.cpu_model in caps.describe()
    assert caps.as_dict()["native_bf16"] is native


def test_explicit_bf16_without_native_support_warns_once_and_still_trains_bf16() -> None:
    native = detect_capabilities("cpu").native_bf16
    precision._warned.clear()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert training_precision("bf16", "cpu") == "bf16"
        assert training_precision("bf16", "cpu") == "bf16"
        assert training_precision("auto", "cpu") == ("bf16" if native else "fp32")
        agent = make_agent("pixels", precision="bf16")
    assert agent.precision == "bf16"
    messages = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert messages == ([] if native else [messages[0]]) and all("emulated" in m for m in messages)


@pytest.mark.filterwarnings("ignore:precision bf16 on a:RuntimeWarning")
def test_auto_keeps_the_run_id_and_the_attempt_records_what_trained(tmp_path) -> None:
    """Three tiny real runs (fp32, bf16, auto) through the worker's attempt stream and the store, as the
    scheduler drives them (without Ray, whose start a loaded 2-core machine can time out): the attempts
    say what trained, the stored configs what was asked, and an auto run's id has no machine in it.
    Beside precision, attempts.kernels (migration 0009): the fp32 run is asked for `kernels: plain`,
    the others take the default `auto`, which is `cpu` on a CPU; the setting changes no run id."""
    native = detect_capabilities("cpu").native_bf16
    specs = {name: tiny_spec(0, method=name, precision=name) for name in ("fp32", "bf16", "auto")}
    assert len({spec.run_id for spec in specs.values()}) == 3
    assert tiny_spec(0, method="auto", precision="auto").run_id == specs["auto"].run_id
    store = Store.open(f"sqlite:///{tmp_path / 'p.db'}")
    store.submit("p", "", list(specs.values()))
    for claim in store.claim("test", 600, limit=3):
        config = json.loads(claim.config_json)
        settings = RunSettings(kernels="plain" if config["agent"]["precision"] == "fp32" else "auto")
        job = Job(claim.run_id, claim.attempt_id, claim.attempt_number, config, str(tmp_path),
                  settings=settings)
        messages = [message for item in stream_attempt(job) for message in item]
        started, finished = messages[0], messages[-1]
        assert isinstance(started, Started) and isinstance(finished, Finished) and finished.outcome == "done"
        records = [r for m in messages if isinstance(m, RecordBatch) for r in m.records]
        store.finish_attempt(claim.attempt_id, "done", env_info=attempt_row({**started.env, **finished.env}),
                             records=records)
    got = {
        method: (json.loads(config)["agent"]["precision"], trained, kernels)
        for method, config, trained, kernels in rows(
            store,
            "SELECT r.method, r.config, a.precision, a.kernels FROM runs r "
            "JOIN attempts a ON a.id = r.visible_attempt_id",
        )
    }
    assert got == {
        "fp32": ("fp32", "fp32", "plain"),
        "bf16": ("bf16", "bf16", "cpu"),
        "auto": ("auto", "bf16" if native else "fp32", "cpu"),
    }
    store.close()


def test_the_kernels_setting_is_checked_and_reaches_the_agent_and_its_summary() -> None:
    with pytest.raises(ValueError, match="kernels: expected one of auto, plain, cpu, found 'fast'"):
        RunSettings(kernels="fast")
    assert RunSettings.from_json(RunSettings(kernels="plain").to_json()).kernels == "plain"
    assert RunSettings().kernels == "auto" and make_agent("pixels").kernels == "cpu"  # on this CPU


def test_run_kernels_is_a_worker_setting_of_the_spec_that_changes_no_run_id() -> None:
    """`--set run.kernels=plain` and a file's `run: {kernels: cpu}` reach the study's settings; the runs'
    ids are the default's; a value other than auto, plain or cpu is refused with the three and a hint."""
    from varstudy.spec import Overrides, SpecError, expand, load_spec, parse_spec

    spec = load_spec("experiments.yaml")
    default = expand(spec, "smoke", Overrides())
    plain = expand(spec, "smoke", Overrides(sets=("run.kernels=plain",)))
    assert (default.settings.kernels, plain.settings.kernels) == ("auto", "plain")
    assert [r.run_id for r in plain.runs] == [r.run_id for r in default.runs]
    expected = "expected one of auto, plain, cpu, found"
    with pytest.raises(SpecError, match=rf"run.kernels: {expected} 'plian'") as error:
        expand(spec, "smoke", Overrides(sets=("run.kernels=plian",)))
    assert error.value.suggestion == "plain"
    run = "  run:  # how the worker runs a job; not part of a run's identity\n"
    text = spec.text.replace(run, run + "    kernels: cpu\n")
    assert expand(parse_spec(text), "smoke", Overrides()).settings.kernels == "cpu"
    with pytest.raises(SpecError, match=rf"defaults.run.kernels: {expected} 'gpu'"):
        parse_spec(text.replace("    kernels: cpu\n", "    kernels: gpu\n"))
