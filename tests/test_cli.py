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


def test_output_path_checks_accept_what_can_be_written_and_create_nothing(tmp_path):
    import pytest

    from app.plumbing.jsonsafe import write_json

    from app.plumbing.options import UsageError, check_output_dir, check_output_file

    nested = tmp_path / "a" / "b" / "out.json"
    check_output_file(nested, "--json")  # missing folders are fine: write_json creates them
    assert not (tmp_path / "a").exists()  # ... but the check itself creates nothing
    write_json(nested, {"x": 1})
    check_output_file(nested, "--json")  # an existing file is fine too
    check_output_dir(tmp_path / "new-folder", "--out")
    assert not (tmp_path / "new-folder").exists()
    with pytest.raises(UsageError, match=r"--json .*is a directory"):
        check_output_file(tmp_path, "--json")
    with pytest.raises(UsageError, match=r"--out .*is a file"):
        check_output_dir(nested, "--out")
    with pytest.raises(UsageError, match=r"--stats-json .*out\.json' is a file, not a folder"):
        check_output_file(nested / "deeper" / "s.json", "--stats-json")


def test_version_names_the_release_and_the_commit():
    import importlib.metadata as im
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-m", "app.cli", "--version"], capture_output=True, text=True, timeout=60,
                         cwd=root)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith(f"slung {im.version('slung')} (")
    if (root / ".git").exists():
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True).stdout
        assert f"commit {head.strip()[:12]}" in out.stdout
    else:
        assert "commit unknown" in out.stdout
