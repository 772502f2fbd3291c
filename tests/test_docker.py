"""docker/ against today's tree, without a docker daemon: the Dockerfiles are parsed, not built.

Every COPY/ADD source must exist in the build context (the repository root) and not be left out by
.dockerignore, and each image must install what scripts/setup.sh installs on a machine (Debian's
Mesa libraries, the pinned torch, the project editable with its dev extras).
"""

from __future__ import annotations

import fnmatch
import glob
import json
import re
import shlex
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
DOCKERFILES = sorted((ROOT / "docker").glob("Dockerfile*"))
PIP_OPTIONS_WITH_VALUE = {"--index-url", "--extra-index-url", "-i", "-c", "--constraint", "-r",
                          "--requirement"}


def _logical_lines(text: str) -> list[str]:
    """Backslash-continued lines joined, comment lines dropped (Dockerfile and shell alike)."""
    lines, current = [], ""
    for raw in text.splitlines():
        if raw.strip().startswith("#"):
            continue
        current += raw.rstrip("\\").rstrip() + " " if raw.rstrip().endswith("\\") else raw
        if not raw.rstrip().endswith("\\"):
            lines.append(current.strip())
            current = ""
    return [line for line in lines if line]


def _instructions(dockerfile: Path) -> list[tuple[str, str]]:
    return [(line.split(None, 1)[0].upper(), line.split(None, 1)[1] if " " in line else "")
            for line in _logical_lines(dockerfile.read_text())]


def _copy_sources(dockerfile: Path) -> list[str]:
    """Sources of the COPY/ADD instructions that read the build context (not `--from` another stage)."""
    sources = []
    for name, args in _instructions(dockerfile):
        if name not in ("COPY", "ADD"):
            continue
        words = [word for word in shlex.split(args) if not word.startswith("--")]
        if args.lstrip().startswith("["):
            words = json.loads(args)
        if any(word.startswith("--from") for word in shlex.split(args)):
            continue
        sources += words[:-1]
    return sources


def _command_args(text: str, command: str) -> list[list[str]]:
    """The arguments of every `<command> install ...` in shell text, up to the next redirect or operator."""
    found = []
    pattern = rf"(?:^|[\s;&|]){re.escape(command)} install (.*?)(?=\s*(?:\|\||&&|>|;|$))"
    for match in re.finditer(pattern, text):
        found.append(shlex.split(match.group(1)))
    return found


def _apt_packages(lines: list[str]) -> set[str]:
    return {word for line in lines for args in _command_args(line, "apt-get") for word in args
            if not word.startswith("-")}


def _pip_requirements(lines: list[str]) -> set[str]:
    """Requirements of every pip install, editable ones as `-e SPEC` (option values skipped)."""
    found = set()
    for line in lines:
        for command in ("pip", "quiet_pip"):
            for args in _command_args(line, command):
                skip = False
                for i, word in enumerate(args):
                    if skip:
                        skip = False
                    elif word in PIP_OPTIONS_WITH_VALUE:
                        skip = True
                    elif word in ("-e", "--editable"):
                        found.add(f"-e {args[i + 1]}")
                        skip = True
                    elif not word.startswith("-"):
                        found.add(word)
    return found


def _run_lines(dockerfile: Path) -> list[str]:
    return [args for name, args in _instructions(dockerfile) if name == "RUN"]


SETUP = _logical_lines((ROOT / "scripts" / "setup.sh").read_text())


def test_the_parsers_read_setup_sh() -> None:
    """Guards the checks below against passing vacuously on a parser that finds nothing."""
    assert _apt_packages(SETUP) == {"libosmesa6", "libegl1", "libgl1", "libglfw3", "libegl-mesa0"}
    assert _pip_requirements(SETUP) == {"pip", "torch==2.13.0", "-e .[dev]"}


def test_there_are_the_two_images() -> None:
    assert [path.name for path in DOCKERFILES] == ["Dockerfile", "Dockerfile.cuda"]


def _ignored(path: str, patterns: list[str]) -> bool:
    parts = Path(path).parts
    return any(fnmatch.fnmatch(path, pattern) or fnmatch.fnmatch(parts[0], pattern) for pattern in patterns)


@pytest.mark.parametrize("dockerfile", DOCKERFILES, ids=lambda path: path.name)
def test_every_copy_source_is_in_the_build_context(dockerfile: Path) -> None:
    sources = _copy_sources(dockerfile)
    assert {"pyproject.toml", "agents", "varstudy", "migrations"} <= set(sources)
    missing = [source for source in sources if not glob.glob(source, root_dir=ROOT)]
    assert not missing, f"{dockerfile.name} copies what the tree lacks: {missing}"
    ignore = ROOT / ".dockerignore"
    patterns = [line.strip() for line in ignore.read_text().splitlines()
                if line.strip() and not line.strip().startswith("#")]
    dropped = [source for source in sources if _ignored(source, patterns)]
    assert not dropped, f".dockerignore leaves out COPY sources: {dropped}"


@pytest.mark.parametrize("dockerfile", DOCKERFILES, ids=lambda path: path.name)
def test_each_image_installs_what_setup_sh_installs(dockerfile: Path) -> None:
    run = _run_lines(dockerfile)
    assert _apt_packages(SETUP) <= _apt_packages(run), f"{dockerfile.name} lacks setup.sh's Mesa libraries"
    wanted = _pip_requirements(SETUP) - {"pip"}  # setup.sh upgrades the virtualenv's own pip first
    assert wanted <= _pip_requirements(run), f"{dockerfile.name}: {wanted - _pip_requirements(run)} missing"
    text = dockerfile.read_text()
    assert text.index("COPY migrations") < text.index('pip install -q -e ".[dev]"'), "installed before copied"


def test_torch_is_pinned_alike_in_pyproject_setup_and_images() -> None:
    pins = {re.search(r"torch==[\w.+]+", path.read_text()).group(0)  # type: ignore[union-attr]
            for path in [ROOT / "pyproject.toml", ROOT / "scripts" / "setup.sh", *DOCKERFILES]}
    assert pins == {"torch==2.13.0"}


def test_compose_builds_the_cpu_image_from_the_repository_root() -> None:
    compose = yaml.safe_load((ROOT / "docker" / "compose.yaml").read_text())
    build = compose["x-varstudy"]["build"]
    assert (ROOT / "docker" / build["context"]).resolve() == ROOT
    assert (ROOT / build["dockerfile"]).is_file()
