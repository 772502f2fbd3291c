"""Write tests/golden/run_ids.json: every study's run ids and checkpoint config hashes.

Run it only when identity changes on purpose (a new HASH_PREFIX in varstudy/runspec.py), never to
make tests/test_run_identity.py pass: `python tests/golden/make_run_ids.py . tests/golden/run_ids.json`
from the repository root. The committed file was made by the code at 8ec406a.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import yaml

from agents.loop import config_hash
from varstudy.spec import Overrides, expand, load_spec

SHRUNK = Overrides(sets=("budget.frames=20000",), seeds=2, obs="states")  # as the README shrinks a study


def main(root: Path, out: Path) -> None:
    spec = load_spec(root / "experiments.yaml")
    names = list(yaml.safe_load((root / "experiments.yaml").read_text())["studies"])
    golden = {}
    for name in names:
        for label, overrides in ((name, Overrides()),
                                 (f"{name} --seeds 2 --obs states --set budget.frames=20000", SHRUNK)):
            plan = expand(spec, name, overrides, max_runs=100_000)
            golden[label] = [[run.run_id, config_hash(run.config)[:16]] for run in plan.runs]
            print(label, len(plan.runs))
    out.write_text(json.dumps(golden, indent=0, sort_keys=True) + "\n")


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))
