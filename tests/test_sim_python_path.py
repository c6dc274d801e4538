"""The simulator's kernels give the same numbers compiled by numba and run as plain Python."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

# A run that goes through every part of the kernels: the rate loop with gyro noise and its
# filters on a clock that splits steps, rotor lag, a landed vehicle taking off, the cable's jerk,
# the load sliding on the floor and lifting off, gusts.
SCRIPT = r"""
import json, sys
import dataclasses as dc
from sim.physics.params import SimParams
from sim.physics.simulator import InitialCondition, Simulator
p = SimParams.default()
p = dc.replace(p, rate_loop=dc.replace(p.rate_loop, gyro_noise_rad_s=0.004),
               wind=dc.replace(p.wind, mean_m_s=(0.5, 0.2, 0.0), gust_sigma_m_s=0.3))
sim = Simulator(p, InitialCondition.landed(p, load_offset_m=(0.35, 0.1)), seed=5)
sim.set_armed(True)
for k in range(int(sys.argv[1])):
    s = sim.state
    sim.set_rate_setpoint((0.05, -0.03, 0.1), p.hover_thrust_norm(with_load=not s.load_on_ground) + 0.04)
    sim.step(4)
print(json.dumps({"x": [float(v).hex() for v in sim.flat_state],
                  "events": [(e.t_s.hex(), e.kind, e.body) for e in sim.events]}))
"""


def _run(jit: bool, n: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    if not jit:
        env["NUMBA_DISABLE_JIT"] = "1"
    out = subprocess.run([sys.executable, "-c", SCRIPT, str(n)], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=600, check=True)
    return json.loads(out.stdout)


def test_jit_and_pure_python_kernels_agree_bit_for_bit():
    n = 150  # 0.6 s: take-off, jerk, the load dragged and lifted
    a = _run(True, n)
    b = _run(False, n)
    xa = np.array([float.fromhex(v) for v in a["x"]])
    xb = np.array([float.fromhex(v) for v in b["x"]])
    assert [e[1:] for e in a["events"]]  # something happened (take-off at least)
    np.testing.assert_array_equal(xa, xb)
    assert a["events"] == b["events"]
