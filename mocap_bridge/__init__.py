"""Qualisys (QTM) real-time stream -> zenoh bridge; the payload codec it shares with the app is :mod:`slung_wire`."""
