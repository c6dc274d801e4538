"""Slung-load flight application: the pure controller math (`app.core`) and the command line."""
