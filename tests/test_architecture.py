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
