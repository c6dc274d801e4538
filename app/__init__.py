"""Slung-load flight application: the pure controller math (`app.core`) and the command line."""

from pathlib import Path as _Path

from app.plumbing.numba_cache import invalidate_stale as _invalidate_stale

#: every module whose source is compiled into app.core's numba kernels (callees included), and
#: the modules that define those kernels (whose cache files are flushed when any source changed)
CORE_KERNEL_SOURCES = ("double_integrator.py", "backstepping.py", "input_map.py", "estimator.py", "thrust_model.py",
                       "attitude.py", "controller.py", "state_estimator.py", "frames.py", "tick_kernels.py")
CORE_KERNEL_MODULES = ("controller", "attitude", "state_estimator")

# before any kernel of app.core is compiled or loaded (this runs before any app.core module)
_invalidate_stale(_Path(__file__).resolve().parent / "core", CORE_KERNEL_SOURCES, CORE_KERNEL_MODULES, "app_core")
