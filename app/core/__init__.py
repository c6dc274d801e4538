"""Pure math of the slung-load system: no I/O, no clocks, no network.

Importing this package must not import mavsdk, zenoh or mcap (tests enforce it), so the same
code runs in flight, in the simulator and in replay.

Conventions used everywhere (see :mod:`app.core.frames`):

* world frame: z up (ENU-like), metres; body frame FLU;
* quaternions are ``(w, x, y, z)``, scalar first, and rotate body vectors into the world
  frame: ``v_world = R(q) @ v_body``;
* PX4 speaks NED world / FRD body: convert only through :mod:`app.core.frames`.
"""
