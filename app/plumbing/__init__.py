"""Plumbing every layer above app.core may use (the deadline schedule, sample statistics).

Nothing here imports the project outside app.core, so app.runtime, sim and the commands can
share it without importing each other."""
