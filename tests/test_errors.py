"""The project's errors have one base each side of the bridge, and typed reasons."""

from __future__ import annotations

import ast
import builtins
import pickle
from pathlib import Path

import pytest

from app.core.controller import ControllerFault, FaultReason
from app.core.errors import ConfigurationError, SlungError
from app.flightlog.replay import ConfigError
from app.runtime.mavsdk_link import LinkRefusal, LinkRefused
from mocap_bridge.config import BridgeConfigError, QtmVersionRefused
from mocap_bridge.errors import BridgeConfigReason, BridgeError
from mocap_bridge.zenoh_config import ZenohOpenError

REPO = Path(__file__).resolve().parents[1]
#: without a project base, each for its reason: control flow inside one module, never seen by a
#: caller (_Stopped); the wire contract's error, which both sides import and which imports
#: neither (CodecError, in the codec that moves to the package both import)
PRIVATE = {"_Stopped", "CodecError"}


def _exception_classes():
    """(package, file, class name, base names) of every class in app, sim and mocap_bridge
    that names a builtin exception among its bases."""
    builtin = {n for n in dir(builtins) if isinstance(getattr(builtins, n), type)
               and issubclass(getattr(builtins, n), BaseException)}
    for pkg in ("app", "sim", "mocap_bridge"):
        for path in sorted((REPO / pkg).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if not isinstance(node, ast.ClassDef):
                    continue
                bases = [b.id if isinstance(b, ast.Name) else getattr(b, "attr", "") for b in node.bases]
                if any(b in builtin for b in bases):
                    yield pkg, path.relative_to(REPO), node.name, bases


def test_every_project_error_derives_from_its_base():
    """A class deriving directly from a builtin exception also names the project's base
    (SlungError; BridgeError in the bridge, which must not import app)."""
    seen, wrong = 0, []
    for pkg, path, name, bases in _exception_classes():
        if name in PRIVATE:
            continue
        seen += 1
        base = "BridgeError" if pkg == "mocap_bridge" else "SlungError"
        if name in ("SlungError", "BridgeError"):
            continue
        if base not in bases:
            wrong.append(f"{path}: class {name}({', '.join(bases)}) does not derive from {base}")
    assert seen >= 12, "the walk must see the project's error classes"
    assert not wrong, "\n".join(wrong)


def test_overlapping_configuration_errors_are_one_class():
    assert ConfigError is ConfigurationError
    assert issubclass(ConfigurationError, SlungError) and issubclass(ConfigurationError, ValueError)


def test_reason_is_typed_kept_and_survives_pickling():
    e = LinkRefused("no autopilot seen", reason=LinkRefusal.NO_AUTOPILOT)
    assert str(e) == "no autopilot seen" and e.reason is LinkRefusal.NO_AUTOPILOT
    assert isinstance(e, RuntimeError) and isinstance(e, SlungError)
    back = pickle.loads(pickle.dumps(e))
    assert str(back) == "no autopilot seen" and back.reason is LinkRefusal.NO_AUTOPILOT
    assert ConfigurationError("x").reason is None


def test_bridge_errors_keep_their_builtin_bases():
    assert issubclass(BridgeConfigError, ValueError) and issubclass(BridgeConfigError, BridgeError)
    assert issubclass(ZenohOpenError, OSError) and issubclass(ZenohOpenError, BridgeError)
    assert QtmVersionRefused("refused").reason is BridgeConfigReason.PROTOCOL_VERSION_REFUSED
    assert not issubclass(BridgeError, SlungError)  # the bridge does not import app


def test_controller_fault_names_its_reason():
    from app.core.controller import FlightController
    from app.core.params import SystemParams
    from app.core.reference import CircleReference

    fc = FlightController(SystemParams())
    ref = CircleReference((0.0, 0.0, 1.0), 1.0, 10.0).sample(0.0)
    state12 = (0.0,) * 8 + (1.0,) + (0.0,) * 3
    with pytest.raises(ControllerFault, match="dt_s") as bad:
        fc.step_floats(-0.004, state12, ref.floats(), (1.0, 0.0, 0.0, 0.0), 0.0)
    assert bad.value.reason is FaultReason.BAD_INPUT and isinstance(bad.value, ValueError)
    with pytest.raises(ControllerFault, match="control law undefined") as undefined:
        fc.step_floats(0.004, (float("nan"),) + state12[1:], ref.floats(), (1.0, 0.0, 0.0, 0.0), 0.0)
    assert undefined.value.reason in (FaultReason.NOT_FINITE, FaultReason.DIVISION_BY_ZERO)
