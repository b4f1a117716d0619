"""The layering rules, held by the suite: library code never imports a CLI
command, the core imports neither hardware, simulator, transport nor node,
the simulator and the drivers never import each other (each end of a wire is
written on its own) nor read scenario files, and no module imports another
that imports it back (function-level imports included)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("fleetctl", "drivers", "sim_backend")
RULES = [  # (importer prefix, imported prefix)
    ("fleetctl.core", "drivers"), ("fleetctl.core", "sim_backend"), ("fleetctl.core", "fleetctl.transport"),
    ("fleetctl.core", "fleetctl.node"), ("fleetctl.core", "fleetctl.commands"),
    ("sim_backend", "drivers"), ("drivers", "sim_backend"), ("drivers", "fleetctl.node"), ("sim_backend", "fleetctl.scenario"),
]


def _under(mod: str, prefix: str) -> bool:
    return mod == prefix or mod.startswith(prefix + ".")


def _graph() -> dict[str, set[str]]:
    files = {}
    for pkg in PACKAGES:
        for p in (ROOT / pkg).rglob("*.py"):
            parts = list(p.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            files[".".join(parts)] = p
    graph = {m: set() for m in files}
    for mod, path in files.items():
        pkg = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join(pkg[: len(pkg) - (node.level - 1)] + ([base] if base else []))
                names = [base] + [f"{base}.{a.name}" for a in node.names]
            graph[mod] |= {n for n in names if n in files}
    return graph


def test_layering_rules_hold():
    broken = [(m, t) for m, targets in _graph().items() for t in targets for a, b in RULES if _under(m, a) and _under(t, b)]
    assert not broken


def test_library_code_never_imports_a_cli_command():
    broken = [(m, t) for m, targets in _graph().items() if not _under(m, "fleetctl.commands") and m != "fleetctl.cli"
              for t in targets if _under(t, "fleetctl.commands") or t == "fleetctl.cli"]
    assert not broken


def test_no_import_cycle():
    graph = {m: {t for t in ts if not ROOT.joinpath(*t.split(".")).is_dir()} for m, ts in _graph().items()}  # packages only re-export
    state: dict[str, int] = {}
    cycles = []

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for t in sorted(graph.get(m, ())):
            if state.get(t) == 1:
                cycles.append(stack[stack.index(t):] + [t] if t in stack else [m, t])
            elif t not in state:
                visit(t, stack + [t])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert not cycles, cycles[:3]
