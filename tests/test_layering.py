"""The layers of the code base: what the pure core loads, and which modules import which.

The core (worlds, graphs, links, faults, the algorithms, the engines, the optima) runs in
a robot process and in sweeps, so it loads neither the emulator's transport and viewer
(zenoh, rerun), nor training (torch, ``swarm.learn``), nor plotting, nor the command line.
Imports are read from the source (every ``import`` statement, inside functions too), so
a module that a test run happens not to exercise is checked all the same; imports by
string (``importlib.import_module``, the algorithm registry) are not counted.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from collections import deque
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("swarm", "robot_agent", "orchestrator")

CORE_MODULES = ("swarm.world", "swarm.graphs", "swarm.views", "swarm.links", "swarm.faults",
                "swarm.convergence", "swarm.wire", "swarm.config", "swarm.metrics", "swarm.algorithms",
                "swarm.engine", "swarm.async_engine", "swarm.optimal", "swarm.optimal_mt",
                "swarm.conformance", "swarm.executors", "swarm")
NOT_IN_CORE = ("zenoh", "rerun", "torch", "matplotlib", "ray", "swarm.cli", "swarm.learn")

_CORE_PROBE = f"""
import importlib, json, sys
for name in {CORE_MODULES!r}:
    importlib.import_module(name)
import swarm
from swarm import algorithms
st, mt = swarm.generate(3, 3, seed=0), swarm.generate_mt(3, seed=0)
for name in algorithms.names():
    alg = algorithms.get(name)
    world = st if "st" in alg.variants else mt
    swarm.solve(world, name, max_iterations=50)
swarm.optimal(st)
swarm.optimal(mt)
print(json.dumps(sorted(sys.modules)))
"""


def test_the_core_loads_no_transport_viewer_training_plotting_or_cli():
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, "-c", _CORE_PROBE], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    loaded = json.loads(proc.stdout.strip().splitlines()[-1])
    bad = sorted(m for m in loaded if any(m == n or m.startswith(n + ".") for n in NOT_IN_CORE))
    assert not bad, f"importing and running the core loaded {bad}"


# -- the import graph, read from the source --------------------------------------------------

def _project_modules() -> dict[str, tuple[Path, bool]]:
    """module name -> (file, is a package's __init__)."""
    mods = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            is_pkg = parts[-1] == "__init__"
            mods[".".join(parts[:-1] if is_pkg else parts)] = (path, is_pkg)
    return mods


def _imports(mods: dict[str, tuple[Path, bool]]) -> dict[str, list[tuple[str, int]]]:
    """module -> [(project module it imports, line)], relative imports resolved and
    ``from pkg import submodule`` counted as importing the submodule."""

    def owner(name: str) -> str | None:      # the project module that ``name`` lies in
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    edges: dict[str, list[tuple[str, int]]] = {}
    for mod, (path, is_pkg) in mods.items():
        package = mod if is_pkg else mod.rpartition(".")[0]
        out = []
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                out += [(owner(a.name), node.lineno) for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[:len(package.split(".")) - (node.level - 1)]
                    source = ".".join(base + ([node.module] if node.module else []))
                else:
                    source = node.module
                for a in node.names:
                    sub = f"{source}.{a.name}"
                    out.append((sub if sub in mods else owner(source), node.lineno))
        edges[mod] = [(t, line) for t, line in out if t is not None and t != mod]
    return edges


def _cycles(edges: dict[str, list[tuple[str, int]]]) -> list[frozenset[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    graph = {m: sorted({t for t, _ in e}) for m, e in edges.items()}
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(frozenset(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _describe(cycle: frozenset[str], edges, mods) -> str:
    """One import loop through the component, with the file and line of each import."""
    start = min(cycle)
    prev, queue = {start: None}, deque([start])
    while queue:
        v = queue.popleft()
        for w, line in sorted(edges[v]):
            if w == start:
                hops, node = [(v, w, line)], v
                while prev[node] is not None:
                    hops.append((prev[node][0], node, prev[node][1]))
                    node = prev[node][0]
                hops.reverse()
                loop = " -> ".join(
                    [start] + [f"{w} ({mods[u][0].relative_to(ROOT)}:{ln})" for u, w, ln in hops])
                rest = sorted(cycle - {u for u, _, _ in hops})
                return loop + (f"; other modules in the same cycle: {', '.join(rest)}" if rest else "")
            if w in cycle and w not in prev:
                prev[w] = (v, line)
                queue.append(w)
    return ", ".join(sorted(cycle))


def test_no_module_under_swarm_algorithms_imports_swarm_learn():
    mods = _project_modules()
    edges = _imports(mods)
    bad = [f"{mods[m][0].relative_to(ROOT)}:{line} imports {t}"
           for m in mods if m.startswith("swarm.algorithms")
           for t, line in edges[m] if t == "swarm.learn" or t.startswith("swarm.learn.")]
    assert not bad, "the algorithms must not depend on training:\n" + "\n".join(bad)


def test_no_import_cycles_between_project_modules():
    mods = _project_modules()
    edges = _imports(mods)
    found = _cycles(edges)
    assert not found, "import cycles:\n" + "\n".join(_describe(c, edges, mods) for c in found)


def test_the_import_reader_and_the_cycle_finder():
    edges = _imports(_project_modules())

    def targets(mod):
        return {t for t, _ in edges[mod]}

    assert "swarm.algorithms.learned_nets" in targets("swarm.algorithms.learned")  # from . import x
    assert "swarm.algorithms" in targets("swarm.engine")             # from . import <package>
    assert "swarm.learn.ppo" in targets("swarm.learn.commands")      # inside a function
    assert "swarm.errors" in targets("orchestrator.cli")             # absolute
    assert "swarm.algorithms.cbba" in targets("swarm.learn.ppo")     # from ..algorithms.cbba
    fake = {"a": [("b", 1)], "b": [("c", 2)], "c": [("a", 3), ("d", 4)], "d": [("d", 5)]}
    assert _cycles(fake) == [frozenset("abc")]
