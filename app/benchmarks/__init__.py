"""Benchmarks of the app (see app.commands.benchmark)."""
