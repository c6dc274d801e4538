"""The vehicle + cable + load model: named state, parameters, the numba right-hand sides, the
hybrid integrator with the PX4-like rate loop, the mocap model, and the single and batch
stepping APIs. Pure computation on simulated time: no I/O besides the kernels' disk cache."""
