"""Qualisys (QTM) real-time stream -> zenoh bridge, and the mocap payload codec."""
