"""MAVLink's numbers have one home, pymavlink's common dialect: no module of the simulated
vehicle or its link spells a MAVLink enum value by hand."""

import ast
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

ROOT = Path(__file__).resolve().parents[1]
MODULES = sorted(p for d in ("sim/px4", "sim/scenarios", "sim/bench", "app/runtime") for p in (ROOT / d).rglob("*.py"))


def _module_constants(path: Path) -> dict[str, object]:
    out = {}
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Constant):
            for t in node.targets:
                if isinstance(t, ast.Name):
                    out[t.id] = node.value.value
    return out


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_mavlink_enum_copied_by_hand(path):
    copied = {n: v for n, v in _module_constants(path).items() if hasattr(mavlink, n)}
    assert not copied, f"{path.relative_to(ROOT)} defines MAVLink's {sorted(copied)}: use pymavlink's"


def test_the_check_would_see_a_copy(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("MAV_RESULT_DENIED = 2\nFORCE_MAGIC = 21196\n")
    assert {n for n in _module_constants(f) if hasattr(mavlink, n)} == {"MAV_RESULT_DENIED"}


def test_commander_values_are_pymavlinks():
    # the PX4 numbers the commander keeps are not MAVLink's (custom modes, the force magic)
    from sim.px4 import commander as C
    assert not any(hasattr(mavlink, n) for n in vars(C) if n.isupper())
    assert C.MainMode.OFFBOARD == 6 and C.AutoSubMode.LOITER == 3  # PX4 custom_mode main/sub modes
