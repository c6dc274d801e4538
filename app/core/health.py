"""The flight's health watchdog (pure): the stated bounds of a slung-load flight, the detectors
that watch them, and the record of every time a flight left them.

Three detectors, fed once per control step by the flight computer in the slung-load phases
(HANDOVER, TRACK, HOVER, SETDOWN; :data:`app.core.phases.SLUNG_PHASES`), on the flight code's
own estimate (nothing the simulator knows):

* **swing**: the angle between the estimated cable direction n (load -> vehicle) and its
  equilibrium direction for the reference, ``n_eq = (p*'' + g e3) / |p*'' + g e3|`` (a load
  that follows p* exactly hangs along n_eq: m p*'' = T n - m g e3), in degrees
  (:func:`swing_deg`). Above ``max_swing_deg`` (10) continuously for ``swing_persist_s``
  (0.5 s) trips the watchdog.
* **load error**: the rms of ``|p_hat - p*|`` over the last ``load_error_window_s`` (2 s) of
  the slung-load phases (:class:`SlidingRms`, a time window, not a count of samples). Above
  ``max_load_error_rms_m`` (0.1 m) trips it (the window is the persistence; it is judged
  once the window is at least half full).
* **oscillation**: a zero-crossing test with hysteresis (:class:`OscillationDetector`) on each
  of the roll and pitch body rates the flight code commands [deg/s] (the attitude loop's
  output: an attitude that oscillates shows there, noise-free), and on each horizontal
  component of the swing vector ``n - n_eq`` [deg] (the cable angle). The signal, less its
  slow mean, must swing from above ``+A`` to below ``-A`` and back for
  ``oscillation_cycles`` (3) full cycles in a row, every half-cycle lasting between
  ``1 / (2 f_hi)`` and ``1 / (2 f_lo)`` (band ``oscillation_band_hz``, 0.5-5 Hz); ``A`` is
  ``rate_oscillation_deg_s`` (30 deg/s) for the rates and ``cable_oscillation_deg`` (3 deg)
  for the cable. A manoeuvre (a 12 s circle, a rest-to-rest leg) is one excursion or below
  the band and does not count; noise does not alternate past the amplitude in rhythm.

Thresholds against the bench (2026-12-24, ``docs/measurements/simulated-time.md``): on the
built-in missions (bench, liftoff, paper-circle, hover, figure8, circle-fast, gust, waypoints,
waypoint-fast) the flight code's estimated swing stays below 2.1 deg (the hover's hanging start
with 10 deg of initial swing; below 0.8 deg elsewhere), the 2 s rms load error below 3.5 cm
(gust), the commanded roll/pitch rates' largest excursion from their slow mean below 24 deg/s
(a single one, waypoint-fast; 16 on circle-fast) and the cable angle's below 1.2 deg: none of
them alternates in rhythm. The bench mission flown with the rate loop's roll/pitch P and D
40 % lower (another airframe's tune) grows a 1.8 Hz pitch oscillation from t = 15 s: the
rates' test trips at 17.4 s (41 deg/s amplitude) with the swing still 1.6 deg; without the
watchdog it swings 21 deg by the set-down.

What it does (:mod:`app.core.phases`): a trip in a slung-load phase is a failsafe HOLD with
the trip's reason, and ``watchdog_hold_s`` (3 s) later FAILSAFE_LAND (the mission is not
resumed). The swing from the vertical in that hold and landing, the load hanging, is recorded
apart (:meth:`HealthMonitor.update_after`; ``max_swing_after_deg`` in :meth:`figures`): the
flight has failed already, but the summaries must say what the load did after the trip.
With ``enabled = False`` nothing is flown differently, but the bounds are still
watched and recorded; so it is for the comparison cascades (``baseline``, ``shaped``: flown to
the mission's end so that their figures can be compared; their large but steady error is
what they are flown to show) unless ``act_on_cascades``.

The record (:attr:`HealthMonitor.violation`): every bound left, even for one step (a swing
above its bound for less than the persistence, an oscillation in a phase that does not act on
it), is recorded with its time and figure; a flight with any is not completed
(``FlightComputer.bounds_violation``). :meth:`HealthMonitor.figures` gives each bound next to
its measured figure for the summaries and ``slung review``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from app.core.errors import ConfigurationError
from app.core.params import G_M_S2
from app.core.validation import check_number

_DEG = 180.0 / math.pi
_ZERO_ACC = (0.0, 0.0, 0.0)
#: what the pre-flight reports say when the watchdog is off
WATCHDOG_OFF = ("OFF ([flight.watchdog] enabled = false): its bounds are recorded, not acted on (a swing or an "
                "oscillation is not held and landed)")
#: the default bound of the load's swing from its equilibrium direction [deg]
MAX_SWING_DEG = 10.0


#: the largest bounds a watchdog takes: beyond them a bound no longer watches anything (the way
#: to stop the watchdog acting is ``enabled = false``, which still records every bound left)
MAX_PERSIST_S = 5.0  # swing_persist_s [s]
MAX_WINDOW_S = 10.0  # load_error_window_s [s]: the rms is judged once half of it is filled
MAX_LOAD_ERROR_RMS_M = 1.0  # max_load_error_rms_m [m]
MAX_RATE_OSCILLATION_DEG_S = 500.0  # rate_oscillation_deg_s [deg/s]


@dataclass(frozen=True)
class HealthBounds:
    """The stated bounds of a slung-load flight and the watchdog's settings (module docstring).
    A bad value raises :class:`ConfigurationError` naming the field (``[flight.watchdog]``)."""

    enabled: bool = True
    max_swing_deg: float = MAX_SWING_DEG
    swing_persist_s: float = 0.5
    max_load_error_rms_m: float = 0.1
    load_error_window_s: float = 2.0
    oscillation_band_hz: tuple[float, float] = (0.5, 5.0)
    rate_oscillation_deg_s: float = 30.0
    cable_oscillation_deg: float = 3.0
    oscillation_cycles: int = 3
    #: HOLD this long after a trip, then FAILSAFE_LAND [s]
    hold_s: float = 3.0
    #: act also when a comparison cascade (``baseline``, ``shaped``) flies the slung-load
    #: phases; by default they are flown to the mission's end for the comparison, their
    #: bounds recorded (not completed) but not acted on
    act_on_cascades: bool = False

    def __post_init__(self) -> None:
        n = "FlightConfig.watchdog"
        for k in ("enabled", "act_on_cascades"):
            if not isinstance(getattr(self, k), bool):
                raise ConfigurationError(f"{n}.{k} must be true or false, got {getattr(self, k)!r}")
        try:
            check_number(f"{n}.max_swing_deg", self.max_swing_deg, lo=0.0, hi=90.0)
            check_number(f"{n}.swing_persist_s", self.swing_persist_s, lo=0.0, lo_open=False, hi=MAX_PERSIST_S)
            check_number(f"{n}.hold_s", self.hold_s, lo=0.0, hi=60.0)
            check_number(f"{n}.max_load_error_rms_m", self.max_load_error_rms_m, lo=0.0, hi=MAX_LOAD_ERROR_RMS_M)
            check_number(f"{n}.load_error_window_s", self.load_error_window_s, lo=0.0, hi=MAX_WINDOW_S)
            check_number(f"{n}.rate_oscillation_deg_s", self.rate_oscillation_deg_s, lo=0.0, hi=MAX_RATE_OSCILLATION_DEG_S)
            check_number(f"{n}.cable_oscillation_deg", self.cable_oscillation_deg, lo=0.0, hi=90.0)
        except ValueError as exc:
            raise ConfigurationError(str(exc)) from None
        c = self.oscillation_cycles
        if isinstance(c, bool) or not isinstance(c, int) or not 1 <= c <= 20:
            raise ConfigurationError(f"{n}.oscillation_cycles must be a whole number of cycles within 1..20, got {c!r}")
        band = self.oscillation_band_hz
        try:
            lo, hi = (float(band[0]), float(band[1])) if len(band) == 2 else (math.nan, math.nan)
        except (TypeError, ValueError):
            lo = hi = math.nan
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
            raise ConfigurationError(f"{n}.oscillation_band_hz must be [low, high] in Hz with 0 < low < high, "
                                     f"got {band!r}")
        object.__setattr__(self, "oscillation_band_hz", (lo, hi))

    def band_problem(self, rate_hz: float, rate_text: str = "", fix: str = "use an upper edge within it (default "
                     "5 Hz)") -> str | None:
        """Why the oscillation band cannot be watched at the control rate ``rate_hz`` [Hz] (its
        upper edge above half of it: the detectors sample at that rate), or None. ``rate_text``
        names where the rate comes from, ``fix`` what to change."""
        hi = self.oscillation_band_hz[1]
        if hi <= 0.5 * rate_hz:
            return None
        return (f"flight.watchdog.oscillation_band_hz upper edge {hi:g} Hz is above half the control rate {rate_text}"
                f"({0.5 * rate_hz:g} Hz): the watchdog samples the rates at the control rate and cannot see an "
                f"oscillation that fast; {fix}")


def _past(x: float, bound: float, decimals: int = 3) -> str:
    """``x`` with ``decimals`` decimals, or as many more as it takes (up to 9) not to read as
    ``bound`` itself (0.1004 beyond 0.1 is "0.1004", not "0.100")."""
    for d in range(decimals, 10):
        text = f"{x:.{d}f}"
        if float(text) != bound:
            return text
    return repr(x)


def swing_deg(n, ref_acc) -> float:
    """Angle [deg] between the cable direction ``n`` (unit, load -> vehicle) and its
    equilibrium direction ``(a* + g e3) / |a* + g e3|`` for the reference acceleration ``a*``
    [m/s^2, world z up] (module docstring). NaN for a non-finite input."""
    ax, ay, az = float(ref_acc[0]), float(ref_acc[1]), float(ref_acc[2]) + G_M_S2
    nx, ny, nz = float(n[0]), float(n[1]), float(n[2])
    na = math.sqrt(ax * ax + ay * ay + az * az)
    nn = math.sqrt(nx * nx + ny * ny + nz * nz)
    if not (na > 0.0 and nn > 0.0):
        return math.nan
    c = (ax * nx + ay * ny + az * nz) / (na * nn)
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def swing_vector_deg(n, ref_acc) -> tuple[float, float]:
    """The horizontal components of ``n - n_eq`` [deg] (small angles: the cable's angle from
    its equilibrium about the world y and x axes; the oscillation detector's cable signal)."""
    ax, ay, az = float(ref_acc[0]), float(ref_acc[1]), float(ref_acc[2]) + G_M_S2
    na = math.sqrt(ax * ax + ay * ay + az * az)
    if not na > 0.0:
        return math.nan, math.nan
    k = 180.0 / math.pi
    return k * (float(n[0]) - ax / na), k * (float(n[1]) - ay / na)


class SlidingRms:
    """The rms of the samples of the last ``window_s`` seconds (time stamps non-decreasing).
    A non-finite sample counts as infinite (the rms is then infinite while it is in the window)."""

    def __init__(self, window_s: float):
        self.window_s = float(window_s)
        self._q: deque = deque()
        self._sum = 0.0
        self._bad = 0  # non-finite samples in the window
        self._n = 0

    def clear(self) -> None:
        self._q.clear()
        self._sum, self._bad = 0.0, 0

    def add(self, t_s: float, value: float) -> None:
        v = float(value)
        q = self._q
        if math.isfinite(v):
            sq = v * v
            self._sum += sq
        else:
            sq = math.inf
            self._bad += 1
        q.append((t_s, sq))
        t0 = t_s - self.window_s
        while q and q[0][0] <= t0 + 1e-12:
            _, old = q.popleft()
            if old == math.inf:
                self._bad -= 1
            else:
                self._sum -= old
        self._n += 1
        if not q:
            self._sum = 0.0
        elif self._n % 1024 == 0:  # the running sum's rounding, reset to the window's exact sum
            self._sum = math.fsum(x for _, x in q if x != math.inf)

    @property
    def span_s(self) -> float:
        """The time the window's samples cover [s] (0 with fewer than two)."""
        return self._q[-1][0] - self._q[0][0] if len(self._q) > 1 else 0.0

    @property
    def rms(self) -> float:
        n = len(self._q)
        if n == 0:
            return math.nan
        if self._bad:
            return math.inf
        return math.sqrt(max(self._sum, 0.0) / n)


class OscillationDetector:
    """Zero-crossing test with hysteresis for a sustained oscillation in a band (module
    docstring). :meth:`update` returns True on the step the oscillation is confirmed (and on
    every later step while it goes on); ``frequency_hz`` and ``amplitude`` describe the last
    confirmed cycles, ``max_amplitude`` the signal's largest excursion from its slow mean
    (the figure the summaries show next to the bound ``a``)."""

    def __init__(self, amplitude: float, band_hz: tuple[float, float], cycles: int):
        self.a = float(amplitude)
        self.f_lo, self.f_hi = float(band_hz[0]), float(band_hz[1])
        self.half_min_s = 0.5 / self.f_hi
        self.half_max_s = 0.5 / self.f_lo
        self.need = 2 * int(cycles)  # half-cycles in a row
        #: time constant of the slow mean the signal is taken about [s]: its high-pass corner
        #: is half the band's lower edge
        self.tau_s = 1.0 / (math.pi * self.f_lo)
        self.reset()
        self.max_amplitude = 0.0
        self.frequency_hz = math.nan
        self.amplitude = math.nan

    def reset(self) -> None:
        self._mean: float | None = None
        self._t: float | None = None
        self._side = 0  # +1 above +A, -1 below -A, 0 not yet either
        self._cross: deque = deque(maxlen=self.need + 1)  # times of the alternations
        self._peak = 0.0  # largest |x - mean| since the last alternation
        self._peaks: deque = deque(maxlen=self.need)
        self.active = False

    def update(self, t_s: float, x: float) -> bool:
        x = float(x)
        if not math.isfinite(x):
            self.reset()
            return False
        if self._mean is None or self._t is None:  # (set together)
            self._mean, self._t = x, t_s
            return False
        dt = t_s - self._t
        self._t = t_s
        if dt > 0.0:
            self._mean += (x - self._mean) * (dt / (self.tau_s + dt))
        y = x - self._mean
        ay = abs(y)
        if ay > self._peak:
            self._peak = ay
        if ay > self.max_amplitude:
            self.max_amplitude = ay
        side = 1 if y > self.a else -1 if y < -self.a else 0
        cr = self._cross
        if side != 0 and side != self._side:
            if self._side != 0:  # an alternation: from beyond +A to beyond -A, or back
                if cr and not (self.half_min_s <= t_s - cr[-1] <= self.half_max_s):
                    cr.clear()  # out of the band: the count starts again from this alternation
                    self._peaks.clear()
                cr.append(t_s)
                self._peaks.append(self._peak)
                self._peak = ay
            self._side = side
        if cr and t_s - cr[-1] > self.half_max_s:  # too long without the next alternation
            cr.clear()
            self._peaks.clear()
            self.active = False
        if len(cr) >= self.need + 1:
            span = cr[-1] - cr[0]
            self.frequency_hz = 0.5 * self.need / span if span > 0.0 else math.nan
            self.amplitude = min(self._peaks)
            self.active = True
        return self.active


#: (key, what the operator reads) of the oscillation detectors, in :meth:`HealthMonitor.update`'s order
OSC_SIGNALS = (("roll_rate", "commanded roll rate", "deg/s"), ("pitch_rate", "commanded pitch rate", "deg/s"),
               ("cable_x", "cable angle about y", "deg"), ("cable_y", "cable angle about x", "deg"))


class HealthMonitor:
    """The detectors of :class:`HealthBounds` and the record of the bounds left (module
    docstring). :meth:`update` once per step in the slung-load phases; ``trip`` is the
    watchdog's reason (the first trip, kept), ``violation`` the record for the verdict."""

    def __init__(self, bounds: HealthBounds | None = None):
        self.b = b = bounds or HealthBounds()
        self.rms = SlidingRms(b.load_error_window_s)
        self.osc = {k: OscillationDetector(b.rate_oscillation_deg_s if k.endswith("rate") else b.cable_oscillation_deg,
                                           b.oscillation_band_hz, b.oscillation_cycles) for k, _, _ in OSC_SIGNALS}
        self._osc_list = tuple((k, what, unit, self.osc[k]) for k, what, unit in OSC_SIGNALS)
        self.trip: str | None = None
        self.trip_s = math.nan
        #: every bound left: ``(time_s, text)``, the first of each kind
        self.left: list = []
        self._left_kinds: set = set()
        self.events: list = []  # ``(time_s, text)`` not yet handed out (drain_events)
        self.history: list = []  # every event of the flight, ``(time_s, text)``
        self.max_swing_deg = math.nan
        self.max_load_error_rms_m = math.nan
        #: the largest swing from the vertical once the slung-load phases were left for a
        #: failsafe (HOLD, FAILSAFE_LAND) with the load still hanging [deg], and when [s]
        self.max_swing_after_deg = math.nan
        self.max_swing_after_t_s = math.nan
        self.swing_deg = math.nan  # this step's
        self.load_error_rms_m = math.nan
        self.samples = 0
        self._swing_since: float | None = None
        self._swing_peak = 0.0
        self._last_t: float | None = None

    # -- the step ---------------------------------------------------------------------------
    def update(self, now_s: float, cable_dir, ref_acc, load_error_m: float, rate_sp_frd_rad_s) -> str | None:
        """One slung-load step: the estimated cable direction n, the load reference's
        acceleration [m/s^2], the load's estimated error ``|p_hat - p*|`` [m] and the body
        rates commanded [rad/s, FRD]. Returns the trip's reason on the step it trips."""
        b = self.b
        if self._last_t is not None and now_s - self._last_t > 0.5:
            self._restart()  # the slung phases were left and entered again: windows start afresh
        self._last_t = now_s
        self.samples += 1
        # the swing and its horizontal components (swing_deg, swing_vector_deg, inlined: every step)
        ax, ay, az = float(ref_acc[0]), float(ref_acc[1]), float(ref_acc[2]) + G_M_S2
        nx, ny, nz = float(cable_dir[0]), float(cable_dir[1]), float(cable_dir[2])
        na = math.sqrt(ax * ax + ay * ay + az * az)
        nn = math.sqrt(nx * nx + ny * ny + nz * nz)
        if na > 0.0 and nn > 0.0:
            c = (ax * nx + ay * ny + az * nz) / (na * nn)
            sw = _DEG * math.acos(1.0 if c > 1.0 else -1.0 if c < -1.0 else c)
            sx, sy = _DEG * (nx - ax / na), _DEG * (ny - ay / na)
        else:
            sw = sx = sy = math.nan
        self.swing_deg = sw
        if sw == sw and not self.max_swing_deg >= sw:
            self.max_swing_deg = sw
        tripped = None
        # swing
        if not sw <= b.max_swing_deg:  # NaN counts as beyond (a cable direction that cannot be judged)
            self._bound_left(now_s, "swing", f"load swing {sw:.1f} deg > {b.max_swing_deg:g} deg bound" if sw == sw else
                             "load swing not finite (the cable direction is undefined)")
            if self._swing_since is None:
                self._swing_since, self._swing_peak = now_s, 0.0
            if sw == sw:
                self._swing_peak = max(self._swing_peak, sw)
            if now_s - self._swing_since >= b.swing_persist_s - 1e-9:
                tripped = (f"load swing {self._swing_peak:.1f} deg > {b.max_swing_deg:g} deg bound for "
                           f"{b.swing_persist_s:g} s")
        else:
            self._swing_since = None
        # load error over the window
        self.rms.add(now_s, load_error_m)
        r = self.load_error_rms_m = self.rms.rms
        if self.rms.span_s >= 0.5 * b.load_error_window_s - 1e-9:
            if r == r and not self.max_load_error_rms_m >= r:
                self.max_load_error_rms_m = r
            if not r <= b.max_load_error_rms_m:
                text = (f"load error rms {_past(r, b.max_load_error_rms_m)} m over {b.load_error_window_s:g} s > "
                        f"{b.max_load_error_rms_m:g} m bound")
                self._bound_left(now_s, "load_error", text)
                tripped = tripped or text
        # oscillations
        vals = (_DEG * float(rate_sp_frd_rad_s[0]), _DEG * float(rate_sp_frd_rad_s[1]), sx, sy)
        for (key, what, unit, d), x in zip(self._osc_list, vals, strict=True):
            if d.update(now_s, x):
                text = (f"sustained oscillation of the {what}: {d.amplitude:.1f} {unit} amplitude at "
                        f"{d.frequency_hz:.2f} Hz for {b.oscillation_cycles} cycles (bound "
                        f"{d.a:g} {unit} in {b.oscillation_band_hz[0]:g}-{b.oscillation_band_hz[1]:g} Hz)")
                self._bound_left(now_s, "osc_" + key, text)
                tripped = tripped or text
        if tripped is not None and self.trip is None:
            self.trip, self.trip_s = tripped, now_s
            self._event(now_s, "watchdog: " + tripped + (": hold, then land" if b.enabled else " (watchdog off: "
                                                          "recorded, not acted on)"))
            return tripped
        return None

    def update_after(self, now_s: float, cable_dir) -> float:
        """One step of a failsafe (HOLD, FAILSAFE_LAND) flown after the slung-load phases,
        with the load hanging: the swing from the vertical [deg] (no reference: the vehicle
        is brought to rest), recorded apart from the bounds (the flight has already failed)
        so that the summaries say what the load did after the trip. Returns the swing."""
        sw = swing_deg(cable_dir, _ZERO_ACC)
        self.swing_deg = sw
        if sw == sw and not self.max_swing_after_deg >= sw:
            self.max_swing_after_deg, self.max_swing_after_t_s = sw, now_s
        return sw

    def _restart(self) -> None:
        self.rms.clear()
        for d in self.osc.values():
            d.reset()
        self._swing_since = None

    def _bound_left(self, now_s: float, kind: str, text: str) -> None:
        if kind in self._left_kinds:
            return
        self._left_kinds.add(kind)
        self.left.append((now_s, text))
        self._event(now_s, f"bound left: {text} (the flight is not completed)")

    def _event(self, now_s: float, text: str) -> None:
        self.events.append((now_s, text))
        self.history.append((now_s, text))

    def drain_events(self) -> list:
        ev, self.events = self.events, []
        return ev

    # -- for the operator -------------------------------------------------------------------
    @property
    def violation(self) -> str | None:
        """Every bound the flight left, each with its figure the first time (None: it stayed
        inside them; the times, on the flight clock, are in ``figures()["left"]``)."""
        if not self.left:
            return None
        return "; ".join(text for _, text in self.left)

    def figures(self) -> dict:
        """Each bound next to its measured figure (JSON-ready; NaN: never measured)."""
        b = self.b
        osc = {key: {"max_amplitude": d.max_amplitude, "bound": d.a, "unit": unit,
                     "detected": ("osc_" + key) in self._left_kinds} for (key, _, unit), d in
               zip(OSC_SIGNALS, self.osc.values(), strict=True)}
        return {"watchdog": b.enabled, "samples": self.samples,
                "max_swing_deg": self.max_swing_deg, "max_swing_bound_deg": b.max_swing_deg,
                "swing_persist_s": b.swing_persist_s,
                "max_swing_after_deg": self.max_swing_after_deg, "max_swing_after_t_s": self.max_swing_after_t_s,
                "max_load_error_rms_m": self.max_load_error_rms_m, "load_error_rms_bound_m": b.max_load_error_rms_m,
                "load_error_window_s": b.load_error_window_s,
                "oscillation": osc, "oscillation_band_hz": list(b.oscillation_band_hz),
                "oscillation_cycles": b.oscillation_cycles,
                "trip": self.trip, "trip_s": self.trip_s, "violation": self.violation,
                "left": [{"t_s": t, "text": text} for t, text in self.left]}


def format_bounds(fig: dict) -> list[str]:
    """Lines for the operator: each bound next to its figure (``figures()``, or its JSON)."""
    def num(v, fmt):
        return fmt.format(v) if isinstance(v, (int, float)) and math.isfinite(v) else "-"
    if not fig:
        return []
    osc = fig.get("oscillation") or {}
    rms = fig.get("max_load_error_rms_m")
    unjudged = fig.get("samples") and not (isinstance(rms, (int, float)) and math.isfinite(rms))
    parts = [f"max swing {num(fig.get('max_swing_deg'), '{:.1f}')} deg (bound {num(fig.get('max_swing_bound_deg'), '{:g}')})",
             f"load error rms over {num(fig.get('load_error_window_s'), '{:g}')} s "
             + ("not judged (the slung-load phases were shorter than half its window)" if unjudged else
                f"max {num(rms, '{:.3f}')} m") + f" (bound {num(fig.get('load_error_rms_bound_m'), '{:g}')})"]
    band = fig.get("oscillation_band_hz") or [math.nan, math.nan]

    def beyond(v) -> bool:
        a, b = v.get("max_amplitude"), v.get("bound")
        return isinstance(a, (int, float)) and isinstance(b, (int, float)) and a > b
    o = [f"{k} {num(v.get('max_amplitude'), '{:.1f}')} {v.get('unit', '')} (bound {num(v.get('bound'), '{:g}')})"
         + (" DETECTED" if v.get("detected") else " past it, not a sustained oscillation" if beyond(v) else "")
         for k, v in osc.items()]
    lines = ["bounds: " + "; ".join(parts)]
    after = fig.get("max_swing_after_deg")
    if isinstance(after, (int, float)) and math.isfinite(after):
        lines.append(f"after the slung-load phases (failsafe hold / land, the load hanging): max swing from the "
                     f"vertical {after:.1f} deg at {num(fig.get('max_swing_after_t_s'), '{:.2f}')} s"
                     + (f" (beyond the {num(fig.get('max_swing_bound_deg'), '{:g}')} deg bound)"
                        if not after <= fig.get("max_swing_bound_deg", math.inf) else ""))
    if o:
        lines.append(f"bounds: oscillation ({fig.get('oscillation_cycles', '?')} cycles in {band[0]:g}-{band[1]:g} Hz), "
                     "largest excursion: " + ", ".join(o))
    if not fig.get("watchdog", True):
        lines.append("bounds: watchdog off (recorded, not acted on)")
    return lines
