"""The modules of `envs.anatomy` import one way (issue 31, "Layers restored").

The data class (`envs.anatomy.vasculature`) imports none of its consumers, even when a patient
with a wall mesh is loaded, measured and written; and no module of the package imports, at the
top or inside a function, one that imports it back.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "envs" / "anatomy"
MESH_PATIENT = Path(__file__).resolve().parent / "data" / "carotid_open.json"


def test_the_data_class_loads_no_mesh_or_sdf_module():
    script = (
        "import json, sys\n"
        "from envs.anatomy.vasculature import Vasculature\n"
        f"patient = Vasculature.load_json({str(MESH_PATIENT)!r})\n"
        "patient.bounds_mm(); patient.to_dict(); patient.statistics()\n"
        "print(json.dumps(sorted(m for m in sys.modules if 'mesh' in m or 'sdf' in m)))\n"
    )
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    done = subprocess.run([sys.executable, "-c", script], cwd=ROOT, env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    loaded = json.loads(done.stdout.strip().splitlines()[-1])
    assert loaded == [], f"importing and using envs.anatomy.vasculature loaded {loaded}"


def _imports(path: Path) -> set[str]:
    """The envs.anatomy modules a file imports anywhere in it (function-level imports included)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        found |= {n.split(".")[2] for n in names if n.startswith("envs.anatomy.") and n.count(".") >= 2}
    return found


def test_no_module_of_the_package_imports_one_that_imports_it_back():
    modules = {p.stem: p for p in PACKAGE.glob("*.py") if p.stem != "__init__"}
    graph = {name: _imports(path) & modules.keys() - {name} for name, path in modules.items()}

    def reaches(start: str, goal: str) -> list[str] | None:
        stack, seen = [[start]], {start}
        while stack:
            chain = stack.pop()
            for nxt in sorted(graph[chain[-1]]):
                if nxt == goal:
                    return chain + [nxt]
                if nxt not in seen:
                    seen.add(nxt)
                    stack.append(chain + [nxt])
        return None

    cycles = [chain for name in sorted(graph) if (chain := reaches(name, name))]
    assert not cycles, "import cycles in envs/anatomy: " + "; ".join(" -> ".join(c) for c in cycles)
