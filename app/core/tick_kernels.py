"""Numba-compiled forms of the per-tick scalar kernels used outside the slung-load law.

:func:`get_tick_kernel` compiles a ``register_jitable`` kernel (the very source that runs as
Python with ``jit=False``) with ``numba.njit(cache=True, error_model="python")`` on first use,
so a division by zero still raises ``ZeroDivisionError`` as the Python source does (the flight
computer turns it into a fault). Its disk cache is guarded like the controller's
(:func:`app.core.controller.get_kernel`): a digest of the kernel modules' sources, flushed
when any of them changed.
"""

from __future__ import annotations

from app.core.attitude import attitude_kernel
from app.core.controller import _invalidate_stale_cache
from app.core.state_estimator import estimate_kernel, filter_update_kernel

_KERNELS = {"attitude": attitude_kernel, "estimate": estimate_kernel, "filter_update": filter_update_kernel}
_JIT: dict[str, object] = {}


def get_tick_kernel(name: str, jit: bool = True):
    """The kernel ``name`` ('attitude', 'estimate', 'filter_update'), JIT-compiled (cached on disk) or pure Python."""
    py = _KERNELS[name]
    if not jit:
        return py
    k = _JIT.get(name)
    if k is None:
        import numba

        k = numba.njit(cache=True, error_model="python")(py)
        _invalidate_stale_cache(k, f"tick_{name}")
        _JIT[name] = k
    return k
