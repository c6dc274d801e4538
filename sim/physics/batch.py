"""Many independent vehicles stepped at once (Monte Carlo).

:class:`BatchSimulator` holds N flat states, inputs and parameter vectors as (N, k) arrays and
advances them with :func:`sim.physics.hybrid.advance_batch`: a numba ``prange`` loop over the vehicles
that calls the *same* one-vehicle step kernel as :class:`sim.physics.simulator.Simulator`
(:func:`sim.physics.hybrid.physics_step`), so batch and single runs are the same physics, bit for bit.
Each vehicle has its own parameters (e.g. randomised masses or thrust biases) and gust seed.

Events are counted per vehicle and kind (:attr:`BatchSimulator.event_counts`) rather than
listed; use the single simulator to look at one run's events in detail.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sim.physics import hybrid
from sim.physics.packing import pack_params
from sim.physics.params import SimParams
from sim.physics.simulator import InitialCondition, named_state
from sim.physics.state import (
    EVENT_KINDS, N_INPUT, N_Y, SU_ARMED, SU_RATE, SU_THRUST, SX_LGND, SX_P, SX_PL, SX_Q, SX_T, SX_TAUT, SX_TENSION,
    SX_V, SX_VGND, SX_VL, SX_W, SimState,
)

_N_CODES = max(EVENT_KINDS) + 1


class BatchSimulator:
    """N independent vehicles.

    Parameters
    ----------
    params : SimParams or sequence of N SimParams
    n : int, optional
        Number of vehicles when ``params`` is a single SimParams (default: the length of
        ``initial`` when that is a sequence).
    initial : InitialCondition or sequence of N, optional
        Default: each vehicle's :meth:`InitialCondition.landed`.
    seeds : sequence of N ints, optional
        Gust seeds (default ``0, 1, ..., N-1``).
    """

    def __init__(self, params: SimParams | Sequence[SimParams], n: int | None = None,
                 initial: InitialCondition | Sequence[InitialCondition] | None = None,
                 seeds: Sequence[int] | None = None):
        if isinstance(params, SimParams):
            if n is None and initial is not None and not isinstance(initial, InitialCondition):
                n = len(initial)
            if n is None or int(n) < 1:
                raise ValueError(f"n must be >= 1 when one SimParams is given, got {n!r}")
            plist = [params] * int(n)
        else:
            plist = list(params)
            if n is not None and n != len(plist):
                raise ValueError(f"n={n} but {len(plist)} SimParams given")
            if not plist:
                raise ValueError("params: empty sequence")
        N = len(plist)
        for i, p in enumerate(plist):
            if not isinstance(p, SimParams):
                raise ValueError(f"params[{i}] must be a SimParams, got {type(p).__name__}")
        if initial is None:
            ilist = [InitialCondition.landed(p) for p in plist]
        elif isinstance(initial, InitialCondition):
            ilist = [initial] * N
        else:
            ilist = list(initial)
            if len(ilist) != N:
                raise ValueError(f"initial: {len(ilist)} initial conditions for {N} vehicles")
        seeds = list(range(N)) if seeds is None else [int(s) for s in seeds]
        if len(seeds) != N:
            raise ValueError(f"seeds: {len(seeds)} seeds for {N} vehicles")
        self.params = plist
        self.n = N
        self.X = np.ascontiguousarray(np.stack([ic.pack(p) for ic, p in zip(ilist, plist, strict=True)]))
        self.PRM = np.ascontiguousarray(np.stack([pack_params(p, s) for p, s in zip(plist, seeds, strict=True)]))
        self.U = np.zeros((N, N_INPUT))
        for i, ic in enumerate(ilist):
            self.U[i, SU_THRUST] = ic.thrust_norm
            self.U[i, SU_ARMED] = 1.0 if ic.armed else 0.0
        #: event_counts[i, code]: cumulative events of vehicle i (codes: sim.state.EV_*)
        self.event_counts = np.zeros((N, _N_CODES), dtype=np.int64)
        ev = np.zeros((16, 3))
        for i in range(N):  # a cable at full length whose ends separate jerks at the start
            for j in range(hybrid.initial_jerk(self.X[i], self.PRM[i], ev)):
                self.event_counts[i, int(ev[j, 1])] += 1
        hybrid.advance_batch(self.X, self.U, self.PRM, 0, self.event_counts)

    # ---- inputs ------------------------------------------------------------------------------
    def set_armed(self, armed) -> None:
        """Arm/disarm all (a bool) or each (an array of N bools)."""
        self.U[:, SU_ARMED] = np.broadcast_to(np.asarray(armed, dtype=bool), (self.n,)).astype(float)

    def set_rate_setpoints(self, rate_sp_frd_rad_s, thrust_norm) -> None:
        """Body-rate setpoints FRD [rad/s] ((3,) or (N, 3)) and normalized thrusts (scalar or (N,))."""
        r = np.broadcast_to(np.asarray(rate_sp_frd_rad_s, dtype=float), (self.n, 3))
        t = np.broadcast_to(np.asarray(thrust_norm, dtype=float), (self.n,))
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(t))):
            raise ValueError("non-finite rate setpoint or thrust")
        self.U[:, SU_RATE:SU_RATE + 3] = r
        self.U[:, SU_THRUST] = np.clip(t, 0.0, 1.0)

    # ---- stepping ----------------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """Advance every vehicle by ``n`` physics steps, inputs held. Raises
        FloatingPointError naming the vehicles whose state became non-finite."""
        hybrid.advance_batch(self.X, self.U, self.PRM, int(n), self.event_counts)
        bad = ~np.isfinite(self.X[:, :N_Y]).all(axis=1)
        if bad.any():
            raise FloatingPointError(f"state became non-finite for vehicles {np.flatnonzero(bad)[:20].tolist()}")

    # ---- outputs (arrays over vehicles) ------------------------------------------------------
    @property
    def t_s(self) -> np.ndarray:
        return self.X[:, SX_T].copy()

    @property
    def vehicle_pos_m(self) -> np.ndarray:
        return self.X[:, SX_P:SX_P + 3].copy()

    @property
    def vehicle_vel_m_s(self) -> np.ndarray:
        return self.X[:, SX_V:SX_V + 3].copy()

    @property
    def vehicle_quat_wxyz(self) -> np.ndarray:
        return self.X[:, SX_Q:SX_Q + 4].copy()

    @property
    def vehicle_rate_flu_rad_s(self) -> np.ndarray:
        return self.X[:, SX_W:SX_W + 3].copy()

    @property
    def load_pos_m(self) -> np.ndarray:
        return self.X[:, SX_PL:SX_PL + 3].copy()

    @property
    def load_vel_m_s(self) -> np.ndarray:
        return self.X[:, SX_VL:SX_VL + 3].copy()

    @property
    def cable_taut(self) -> np.ndarray:
        return self.X[:, SX_TAUT] > 0.5

    @property
    def cable_tension_n(self) -> np.ndarray:
        return self.X[:, SX_TENSION].copy()

    @property
    def vehicle_on_ground(self) -> np.ndarray:
        return self.X[:, SX_VGND] > 0.5

    @property
    def load_on_ground(self) -> np.ndarray:
        return self.X[:, SX_LGND] > 0.5

    def state(self, i: int) -> SimState:
        """The named state of vehicle ``i``."""
        return named_state(self.X[i], self.params[i])

    def event_count(self, kind: str, body: str) -> np.ndarray:
        """Per-vehicle count of events of ``kind`` on ``body`` (e.g. ``"impact", "cable"``)."""
        for code, kb in EVENT_KINDS.items():
            if kb == (kind, body):
                return self.event_counts[:, code].copy()
        raise ValueError(f"unknown event kind/body {kind!r}/{body!r} (known: {sorted(EVENT_KINDS.values())})")

