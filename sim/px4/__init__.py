"""PX4-like vehicle emulation for the bench: commander, position control, parameters and the
MAVLink endpoint (pymavlink over UDP) that the real MAVSDK talks to."""
