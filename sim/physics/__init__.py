"""The vehicle + cable + load model: named state, parameters, the numba right-hand sides, the
hybrid integrator with the PX4-like rate loop, the mocap model, and the single and batch
stepping APIs. Pure computation on simulated time; the kernels' disk cache is guarded here."""

from pathlib import Path as _Path

from app.plumbing.numba_cache import invalidate_stale as _invalidate_stale

#: every module compiled into the physics kernels (paths relative to this package: the thrust
#: curve of app/core is compiled into the mixer), and the modules that define kernels
KERNEL_SOURCES = ("hybrid.py", "dynamics.py", "rate_loop.py", "params.py", "packing.py", "state.py",
                  "../../app/core/thrust_model.py")
KERNEL_MODULES = ("hybrid", "dynamics", "rate_loop")

# before any kernel module of this package is imported (a package's __init__ runs first)
_invalidate_stale(_Path(__file__).resolve().parent, KERNEL_SOURCES, KERNEL_MODULES, "hybrid")
