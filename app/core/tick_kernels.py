"""Numba-compiled forms of the per-tick scalar kernels used outside the slung-load law: the
attitude layer (:func:`app.core.attitude.attitude_kernel`), the point filters' update and the
state estimate (:func:`app.core.state_estimator.filter_update_kernel`,
:func:`~app.core.state_estimator.estimate_kernel`), and the estimator's model input
(:func:`~app.core.state_estimator.model_input_kernel`).

:func:`get_tick_kernel` compiles a ``register_jitable`` kernel (the very source that runs as
Python with ``jit=False``) with ``numba.njit(cache=True, error_model="python")``, so a
division by zero still raises ``ZeroDivisionError`` as the Python source does (the flight
computer turns it into a fault). The first request compiles (or loads from the disk cache)
*all* of them and runs each once on the argument types of the flight code, so that this
happens where the estimator is made (the flight computer's construction, before flight) and
never in a control step. The disk cache is guarded before any kernel is loaded
(:mod:`app.plumbing.numba_cache`, called from ``app/__init__.py``): a digest of the kernel
modules' sources, the cache flushed when any of them changed.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from app.core.attitude import attitude_kernel
from app.core.state_estimator import estimate_kernel, filter_update_kernel, model_input_kernel

_KERNELS: dict[str, Callable[..., Any]] = {"attitude": attitude_kernel, "estimate": estimate_kernel, "filter_update": filter_update_kernel,
            "model_input": model_input_kernel}

_F9 = (0.0,) * 9
#: one call of each kernel with the argument types of the flight code (floats, bools, ints)
_WARM_UP_ARGS = {
    "attitude": (15.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 6.0, 4.0, 10.0, 30.0, 0.3),
    "estimate": (0.01, 0.5, 0.1, 9.81, 10, True, 0.0, True, 0.0, 1, 0.1, *_F9, True, 0.0, 0.0, 0.0,
                 True, 0.0, True, 0.0, 1, 0.1, *_F9, False, 0.0, 0.0, 0.0),
    "filter_update": (0.005, *_F9, 1e-6, 0.0, 0.0, 1.0, 0.0, 100.0, 0.0, 0.0, 0.0, True, 0.0, 0.0, 0.0, 20.0,
                      2.5e-7, 30.0, 0.05),
    "model_input": (0.4, 30.0, 0.3, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.4, 0.15, 0.5, 0.0, 0.0, 1.0,
                    0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, True, False, 0.0, 0.0, 9.81),
}
_JIT: dict[str, Callable[..., Any]] = {}


def get_tick_kernel(name: str, jit: bool = True):
    """The kernel ``name`` ('attitude', 'estimate', 'filter_update', 'model_input'), JIT-compiled (cached on
    disk) or pure Python."""
    py = _KERNELS[name]
    if not jit:
        return py
    if not _JIT:
        import numba

        for n, f in _KERNELS.items():
            k = numba.njit(cache=True, error_model="python")(f)
            k(*_WARM_UP_ARGS[n])
            _JIT[n] = k
    return _JIT[name]
