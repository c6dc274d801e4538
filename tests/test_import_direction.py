"""Every import in the project runs one way, down the data flow.

Layers, each allowed to import only those listed (and itself):

    slung_wire       the wire contract of bridge and app (frame types, codec, key names, sources):
                     nothing of the project
    app.core         pure math and flight logic: slung_wire
    app.plumbing     JSON reports, percentiles, ports, options, the deadline schedule
    mocap_bridge     QTM -> zenoh: slung_wire only (it runs on the QTM PC without ``app``)
    app.runtime      the real-time flight application (mocap in, MAVSDK out); not the bridge
    app.flightlog    the MCAP flight log, its review and replay
    sim.physics      the vehicle + cable + load model
    sim.px4          the PX4-like autopilot; a real PX4 SITL (SIH): its start
    sim.scenarios    the flight code flown in simulated time (the loop body it shares with app.runtime
                     is app.core.loop): not app.runtime
    sim.bench        the real-time bench endpoints and the process rig
    app.benchmarks   measurements (the top, below the command line): the benchmark targets, the fault
                     campaign, the soak
    app.commands     the command line's subcommands, thin front ends; app.cli dispatches to them

The check reads every file's syntax tree, imports inside functions included, so a lazy import
cannot get around it; and no module may import by string (``importlib.import_module``,
``__import__``).
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("app", "sim", "mocap_bridge", "slung_wire")

_WIRE = {"slung_wire"}
_BASE = _WIRE | {"app.core", "app.plumbing"}
#: each layer's allowed imports: what it needs, nothing more (a new edge is a decision, made here)
ALLOWED: dict[str, set[str]] = {
    "slung_wire": set(),
    "app.core": _WIRE,
    "app.plumbing": {"app.core"},
    "mocap_bridge": _WIRE,
    "app.runtime": set(_BASE),
    "app.flightlog": _BASE | {"app.runtime"},
    "sim": {"app.core"},  # sim/__init__.py and the paper model
    "sim.physics": set(_BASE),
    "sim.px4": _BASE | {"sim.physics"},
    "sim.scenarios": _BASE | {"sim.physics", "sim.px4"},
    "sim.bench": _BASE | {"mocap_bridge", "sim.physics", "sim.px4", "sim.scenarios"},
    "app.benchmarks": _BASE | {"app.flightlog", "mocap_bridge", "sim.bench", "sim.physics", "sim.px4",
                               "sim.scenarios"},
    "app.commands": _BASE | {"app.benchmarks", "app.flightlog", "app.runtime", "mocap_bridge", "sim", "sim.bench",
                             "sim.px4", "sim.scenarios"},
    # app/cli.py, app/__init__.py, app/docs_reference.py
    "app": {"app.commands", "app.core", "app.flightlog", "app.plumbing", "app.runtime", "mocap_bridge",
            "sim.physics", "sim.scenarios"},
}


def layer(module: str) -> str:
    """The layer a dotted module name belongs to (a key of ALLOWED)."""
    parts = module.split(".")
    if parts[0] in ("mocap_bridge", "slung_wire"):
        return parts[0]
    if len(parts) >= 2 and ".".join(parts[:2]) in ALLOWED:
        return ".".join(parts[:2])
    return parts[0]


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def violations(module: str, source: str, is_package: bool = False) -> list[str]:
    """Every import of ``source`` (the text of ``module``) that breaks the layering, and every
    import by string, as readable lines."""
    own = layer(module)
    allowed = ALLOWED.get(own, set()) | {own}
    out = []
    for node in ast.walk(ast.parse(source)):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                base = base[: len(base) - node.level + (1 if is_package else 0)]
                prefix = ".".join(base + ([node.module] if node.module else []))
                targets = [prefix]
            else:
                targets = [node.module or ""]
            # `from app import commands` imports app.commands
            targets += [f"{targets[0]}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
            if name in ("import_module", "__import__"):
                out.append(f"{module}:{node.lineno} imports by string ({name})")
            continue
        for t in targets:
            if t.split(".")[0] not in PACKAGES:
                continue
            tl = layer(t)
            # `from app import x`: the package `app` itself is not a layer to depend on
            if t in PACKAGES and isinstance(node, ast.ImportFrom):
                continue
            if tl not in allowed:
                out.append(f"{module}:{node.lineno} ({own}) imports {t} ({tl})")
    return sorted(set(out))


def _project_files():
    for pkg in PACKAGES:
        yield from sorted((REPO / pkg).rglob("*.py"))


def test_every_import_runs_down_the_layers():
    problems = []
    files = list(_project_files())
    assert len(files) > 100, "the walk must see the whole tree"
    for path in files:
        problems += violations(module_name(path), path.read_text(), path.name == "__init__.py")
    assert not problems, "wrong-way imports:\n" + "\n".join(problems)


def test_every_module_is_in_a_layer():
    unknown = sorted({layer(module_name(p)) for p in _project_files()} - set(ALLOWED))
    assert not unknown, f"modules outside every layer: {unknown}"


@pytest.mark.parametrize("module, source", [
    # the physics thread depending on the command line
    ("sim.bench.realtime", "from app.commands.common import write_json\n"),
    ("sim.scenarios.montecarlo", "def f():\n    from app.commands.common import percentiles\n"),
    # the bridge depending on the simulator
    ("mocap_bridge.benchmark", "def f():\n    from sim.bench.qtm.server import QtmServer\n"),
    ("mocap_bridge.bridge", "import sim\n"),
    # the bridge (on the QTM PC) importing the flight application, the runtime the bridge
    ("mocap_bridge.qtm_frames", "from app.core.frames import quat_to_rotmat\n"),
    ("mocap_bridge.cli", "from app.plumbing.net import free_local_port\n"),
    ("app.runtime.app", "from mocap_bridge.zenoh_config import ZenohSettings\n"),
    # the wire contract importing anything of the project
    ("slung_wire.codec", "from app.core.mocap_types import MocapFrame\n"),
    ("slung_wire.keys", "from mocap_bridge import zenoh_config\n"),
    # the pure core doing I/O through another layer
    ("app.core.controller", "from app.plumbing.net import free_local_port\n"),
    ("app.core.flight", "from sim.physics.params import G_M_S2\n"),
    # string imports that reach around the check
    ("app.cli", "import importlib\nm = importlib.import_module('sim.cli')\n"),
    ("app.commands.benchmark", "m = __import__('mocap_bridge.benchmark')\n"),
    # below the command line, nothing imports it
    ("app.benchmarks.sim", "from app.commands import common\n"),
    ("app.benchmarks.fault_campaign", "def f():\n    from app.commands.fly import log_summary\n"),
    ("app.runtime.app", "from app.commands.fly import run\n"),
    ("sim.px4.commander", "from sim.scenarios.runner import run_scenario\n"),
    # the simulated-time runner depending on the real-time application
    ("sim.scenarios.sim_link", "from app.runtime.mavsdk_link import MavsdkLink\n"),
    ("app.flightlog.replay", "from ..commands import replay\n"),
])
def test_the_check_catches_wrong_way_imports(module, source):
    assert violations(module, source), f"{module}: {source!r} was let through"


def test_the_check_lets_the_right_way_through():
    assert violations("app.commands.sim", "from sim.bench.runtime import build\nfrom app.benchmarks import sim\n") == []
    assert violations("sim.scenarios.runner", "from app.core.loop import FlightLoop\n") == []
    assert violations("app.core.flight", "from app.core import phases\nfrom . import phases\n") == []
    assert violations("mocap_bridge.bridge", "from slung_wire import codec\nfrom mocap_bridge import keys\n") == []
    assert violations("app.core.flight", "from slung_wire.mocap_types import MocapFrame\n") == []


# ---- the bridge runs without the flight application; the wire contract is pure -------------
def _modules_loaded_by(statement: str) -> list[str]:
    """The project's modules (and zenoh, qtm_rt) a fresh interpreter has loaded after ``statement``."""
    code = (f"import sys; {statement}; print(' '.join(sorted(m for m in sys.modules "
            "if m.split('.')[0] in ('app', 'sim', 'mocap_bridge', 'slung_wire', 'zenoh', 'qtm_rt'))))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(REPO)})
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


@pytest.mark.parametrize("module", ["mocap_bridge.bridge", "mocap_bridge.cli"])
def test_the_bridge_imports_nothing_of_the_app(module):
    loaded = _modules_loaded_by(f"import {module}")
    assert module in loaded and "slung_wire.codec" in loaded  # the check sees what was imported
    app = [m for m in loaded if m == "app" or m.startswith("app.") or m == "sim" or m.startswith("sim.")]
    assert not app, f"importing {module} loads {app} (app/__init__.py's numba cache handling on the QTM PC)"


def test_the_wire_contract_imports_no_zenoh_and_no_qtm():
    modules = [f"slung_wire.{p.stem}" for p in sorted((REPO / "slung_wire").glob("*.py")) if p.stem != "__init__"]
    loaded = _modules_loaded_by("import " + ", ".join(modules))
    assert "slung_wire.codec" in loaded
    assert [m for m in loaded if not m.startswith("slung_wire")] == []


def test_the_wire_contract_does_no_file_io():
    files = sorted((REPO / "slung_wire").rglob("*.py"))
    assert len(files) >= 5
    problems = [p for path in files for p in io_uses(module_name(path), path.read_text())]
    assert not problems, "file I/O in the wire contract:\n" + "\n".join(problems)


# ---- app.core does no file I/O ---------------------------------------------------------------
#: modules whose import in app.core means file or process I/O
IO_MODULES = {"os", "pathlib", "shutil", "io", "tempfile", "glob", "subprocess", "socket"}
#: attribute calls that read or write files (Path methods, os functions)
IO_CALLS = {"read_text", "write_text", "read_bytes", "write_bytes", "unlink", "mkdir", "rmdir", "makedirs",
            "remove", "rename", "replace_file", "glob", "rglob", "touch"}


def io_uses(module: str, source: str) -> list[str]:
    """Every file I/O in ``source``: ``open(...)``, an import of an I/O module, a file-method call."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [f"{module}:{node.lineno} imports {a.name}" for a in node.names if a.name.split(".")[0] in IO_MODULES]
        elif isinstance(node, ast.ImportFrom) and not node.level and (node.module or "").split(".")[0] in IO_MODULES:
            out.append(f"{module}:{node.lineno} imports from {node.module}")
        elif isinstance(node, ast.Call):
            f = node.func
            if isinstance(f, ast.Name) and f.id == "open":
                out.append(f"{module}:{node.lineno} calls open()")
            elif isinstance(f, ast.Attribute) and f.attr in IO_CALLS:
                out.append(f"{module}:{node.lineno} calls .{f.attr}()")
    return out


def test_the_core_does_no_file_io():
    files = sorted((REPO / "app" / "core").rglob("*.py"))
    assert len(files) > 10
    problems = [p for path in files for p in io_uses(module_name(path), path.read_text())]
    assert not problems, "file I/O in the pure core:\n" + "\n".join(problems)


@pytest.mark.parametrize("source", [
    "def f(p):\n    with open(p) as fh:\n        return fh.read()\n",
    "import os\n",
    "from pathlib import Path\n",
    "def f(p):\n    p.write_text('x')\n",
    "def f(d):\n    import os.path\n",
])
def test_the_io_check_catches_file_io(source):
    assert io_uses("app.core.x", source)
