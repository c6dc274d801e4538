"""The real-time bench: the physics thread on a deadline schedule, the QTM-protocol server, the
mocap pump, fault injection, network relays, and the rig that starts sim, bridge and app as
separate processes. The PX4-like vehicle itself lives in :mod:`sim.px4`."""
