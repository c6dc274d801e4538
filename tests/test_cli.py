import subprocess
import sys


def test_top_level_help_lists_commands():
    out = subprocess.run([sys.executable, "-m", "app.cli", "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    for name in ("paper", "simulate", "sim", "bridge", "benchmark"):
        assert name in out.stdout
    # every subcommand on its own line of the list ("sim" is also a prefix of "simulate")
    from app.cli import SUBCOMMANDS

    listed = [ln.split()[0] for ln in out.stdout.splitlines() if ln.startswith("  ")]
    assert listed == list(SUBCOMMANDS)


def test_unknown_command_is_refused_by_name():
    out = subprocess.run([sys.executable, "-m", "app.cli", "fly-to-the-moon"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "fly-to-the-moon" in out.stderr
