"""Everything that stands in for the world on the bench.

- :mod:`sim.paper_model`: the paper's taut-cable model, eqs. (1)-(3) (``slung paper``).
- :mod:`sim.physics`: the hybrid-dynamics vehicle + cable + load simulator.
- :mod:`sim.px4`: the PX4-like autopilot (commander, position control, parameters, MAVLink).
- :mod:`sim.scenarios`: the flight code flown in simulated time (runner, Monte Carlo, checks).
- :mod:`sim.bench`: the real-time bench (physics thread, QTM server, faults, relays, rig).

Imports run one way: ``sim`` may use ``slung_wire``, ``app.core`` (the shared loop body
``app.core.loop`` included), ``app.plumbing`` and ``mocap_bridge``; nothing below the command
line imports ``sim``.
"""
