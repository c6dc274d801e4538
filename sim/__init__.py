"""Simulators: the paper model, the hybrid-dynamics vehicle+load simulator, and bench endpoints."""
