"""The layer rules of docs/architecture.md, read from every module's imports (ast).

Every ``import`` counts, also one inside a function or under ``TYPE_CHECKING``: a lazy import
of an adapter is still a dependency on it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import roompose

ROOT = Path(roompose.__file__).parent

#: Packages that may import only these roompose packages / top-level modules.
ALLOWED: dict[str, set[str]] = {
    "core": {"core", "errors"},
    "nav350": {"nav350", "core", "errors"},
    "sim": {"sim", "core", "errors"},
    "poses": {"poses", "core"},
    "store": {"store", "core", "errors"},
}
#: Packages that must not import these (the adapters and the composition above them).
FORBIDDEN: dict[str, set[str]] = {
    "runtime": {"api", "mqtt", "commands", "benchmarks", "cli"},
    "api": {"mqtt", "commands", "benchmarks", "cli"},
    "mqtt": {"api", "commands", "benchmarks", "cli"},
    "settings": {"api", "runtime", "store", "commands", "benchmarks", "cli"},
    "odomsg": {"api", "mqtt", "runtime", "store", "commands", "benchmarks", "cli"},
    # The cluster layer wires runtime sessions to leases; it is no adapter.
    "cluster": {"api", "mqtt", "commands", "benchmarks", "cli"},
}
#: The settings' MQTT block is its schema module (pure pydantic), the one upward edge.
EXCEPTIONS = {("settings", "roompose.mqtt.config"), ("settings", "roompose.mqtt")}
#: The pure numeric core and codec do no I/O and run no event loop.
PURE = {"core", "nav350", "sim"}
IO_MODULES = {
    "asyncio", "socket", "selectors", "threading", "multiprocessing", "subprocess",
    "sqlalchemy", "fastapi", "starlette", "uvicorn", "aiomqtt", "httpx",
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path, mod: str) -> set[str]:
    """Absolute names of everything the module ``mod`` (at ``path``) imports."""
    package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                out.add(".".join(base + ([node.module] if node.module else [])))
            else:
                assert node.module is not None
                out.add(node.module)
    return out


def _layer(mod: str) -> str:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else "roompose"


def _violations(mod: str, imports: set[str]) -> list[str]:
    layer = _layer(mod)
    bad: list[str] = []
    for name in sorted(imports):
        top = name.split(".")[0]
        if layer in PURE and top in IO_MODULES:
            bad.append(f"{name} (I/O or event loop in the pure {layer}/)")
        if top != "roompose" or (layer, name) in EXCEPTIONS:
            continue
        target = _layer(name)
        if layer in ALLOWED and target not in ALLOWED[layer] and target != "roompose":
            bad.append(f"{name} ({layer}/ may import only {sorted(ALLOWED[layer])})")
        if target in FORBIDDEN.get(layer, set()):
            bad.append(f"{name} ({layer} must not import {target})")
    return bad


MODULES = sorted(ROOT.rglob("*.py"))


def test_the_tree_is_read() -> None:
    layers = {_layer(_module_name(p)) for p in MODULES}
    assert {"core", "nav350", "sim", "poses", "runtime", "api", "mqtt", "store"} <= layers


@pytest.mark.parametrize("path", MODULES, ids=_module_name)
def test_layer_rules(path: Path) -> None:
    mod = _module_name(path)
    bad = _violations(mod, _imports(path, mod))
    assert not bad, f"{mod} breaks the layer rules: " + "; ".join(bad)


def test_a_lazy_adapter_import_and_io_in_the_core_are_caught(tmp_path: Path) -> None:
    probe = tmp_path / "probe.py"
    probe.write_text(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from ..api import app\n"
        "def f():\n    from roompose.mqtt.bridge import MqttBridge\n"
    )
    found = _imports(probe, "roompose.runtime.probe")
    assert {"roompose.api", "roompose.mqtt.bridge"} <= found
    assert len(_violations("roompose.runtime.probe", found)) == 2
    assert _violations("roompose.core.probe", {"asyncio", "roompose.poses"})
    assert not _violations("roompose.mqtt.probe", {"roompose.runtime.ports", "roompose.poses"})


#: The longest a function may be (``def`` line to last line), issue 12's "~60 lines".
MAX_FUNCTION_LINES = 60
#: Functions allowed to be longer, "module.qualname" → why. A flat numeric kernel says so in a
#: comment at its ``def``; anything else here is a debt with a reason, not a precedent.
LONG_FUNCTIONS: dict[str, str] = {
    "roompose.core.polycross.first_proper_crossing": "flat kernel: sweep with a list-backed treap",
    "roompose.core.roomschema.room_json_schema": "data literal: the roompose.room/1 JSON schema",
    "roompose.core.align.gn._linearise": "flat kernel: the tracker's Gauss-Newton pass",
    "roompose.core.align.gn._statistics": "flat kernel: the fit's covariance products",
    "roompose.core.align.gn.fit_with_twist": "flat kernel: the de-skewing Gauss-Newton",
    "roompose.core.align.paper.gauss_newton": "flat kernel: the paper's Gauss-Newton",
    "roompose.core.deskew.deskew": "flat kernel: the tracker's per-frame de-skew",
    "roompose.sim.raycast.cast_segments_sparse": "flat kernel: the simulator's ray caster",
    "roompose.nav350.framing.Framer._next_a": "flat kernel: the byte-level framing state machine",
    "roompose.benchmarks.service._run_level": "split pending (file under change)",
    "roompose.api.app._install_error_handlers": "split pending (file under change)",
    "roompose.benchmarks.cluster._main": "split pending (file under change: the cluster work)",
}


def _function_lengths(path: Path, mod: str) -> dict[str, int]:
    """Every function and method of the module (nested ones too) → its length in lines."""
    out: dict[str, int] = {}

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                name = f"{prefix}{child.name}"
                assert child.end_lineno is not None
                out[name] = child.end_lineno - child.lineno + 1
                visit(child, f"{name}.")
            elif isinstance(child, ast.ClassDef):
                visit(child, f"{prefix}{child.name}.")
            else:
                visit(child, prefix)

    visit(ast.parse(path.read_text(encoding="utf-8")), f"{mod}.")
    return out


def _too_long(lengths: dict[str, int], limit: int = MAX_FUNCTION_LINES) -> list[str]:
    return [f"{name} ({n} lines)" for name, n in sorted(lengths.items())
            if n > limit and name not in LONG_FUNCTIONS]


def _all_lengths() -> dict[str, int]:
    out: dict[str, int] = {}
    for path in MODULES:
        out.update(_function_lengths(path, _module_name(path)))
    return out


def test_no_function_is_over_the_length_limit() -> None:
    bad = _too_long(_all_lengths())
    assert not bad, (
        f"over {MAX_FUNCTION_LINES} lines (split them, or list a flat kernel in LONG_FUNCTIONS "
        "with a comment at its def saying why): " + "; ".join(bad)
    )


def test_the_long_function_allow_list_is_not_stale() -> None:
    lengths = _all_lengths()
    stale = [name for name in sorted(LONG_FUNCTIONS) if lengths.get(name, 0) <= MAX_FUNCTION_LINES]
    assert not stale, "no longer exist or are short now, drop from LONG_FUNCTIONS: " + ", ".join(stale)


def test_a_long_function_is_caught(tmp_path: Path) -> None:
    probe = tmp_path / "probe.py"
    body = "".join(f"        x{i} = {i}\n" for i in range(MAX_FUNCTION_LINES))
    probe.write_text(f"class C:\n    def m(self):\n{body}\ndef short():\n    pass\n")
    lengths = _function_lengths(probe, "roompose.probe")
    assert lengths["roompose.probe.short"] == 2
    assert _too_long(lengths) == [f"roompose.probe.C.m ({MAX_FUNCTION_LINES + 1} lines)"]
