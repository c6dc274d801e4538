"""The on-disk numba cache guard (app.plumbing.numba_cache): a change of any kernel source
flushes the kernel modules' cached machine code, nothing else; an unchanged tree keeps it."""

from __future__ import annotations

from pathlib import Path

import pytest

import app
from app.plumbing import numba_cache


@pytest.fixture
def pkg(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    (tmp_path / "kern.py").write_text("def k(x):\n    return x\n")
    (tmp_path / "helper.py").write_text("C = 1\n")
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    return tmp_path


def _cached(pkg: Path, stem: str = "kern") -> list[Path]:
    files = [pkg / "__pycache__" / f"{stem}.k-1.py311.nbi", pkg / "__pycache__" / f"{stem}.k-1.py311.nbc"]
    for f in files:
        f.write_bytes(b"machine code")
    return files


def _guard(pkg):
    return numba_cache.invalidate_stale(pkg, ("kern.py", "helper.py"), ("kern",), "test")


def test_a_changed_callee_flushes_the_kernel_cache(pkg):
    _guard(pkg)  # first run: the stamp is written
    files = _cached(pkg)
    other = _cached(pkg, "unrelated")
    assert _guard(pkg) is False and all(f.exists() for f in files), "an unchanged tree must keep its cache"
    (pkg / "helper.py").write_text("C = 2\n")  # a callee in another module: numba itself would not see it
    assert _guard(pkg) is True
    assert not any(f.exists() for f in files), "stale machine code survived a source change"
    assert all(f.exists() for f in other), "only the kernel modules' cache files are flushed"
    assert (pkg / "__pycache__" / "test.kernels.sha256").read_text() == \
        numba_cache.sources_digest([pkg / "kern.py", pkg / "helper.py"])


def test_the_cache_dir_follows_numba_cache_dir(pkg, tmp_path_factory, monkeypatch):
    user = tmp_path_factory.mktemp("numba_user")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(user))
    (d,) = numba_cache.cache_dirs(pkg)
    assert d.parent == user and d.name.startswith(pkg.name + "_")
    _guard(pkg)
    assert (d / "test.kernels.sha256").exists() and not (pkg / "__pycache__" / "test.kernels.sha256").exists()


def test_a_missing_source_changes_nothing(pkg):
    files = _cached(pkg)
    assert numba_cache.invalidate_stale(pkg, ("kern.py", "gone.py"), ("kern",), "test") is False
    assert all(f.exists() for f in files)


def test_importing_app_stamps_the_core_kernel_sources():
    """``import app`` ran the guard over app/core before any kernel loaded: the stored digest
    is the one of today's sources (in the tree's numba cache directory)."""
    core = Path(app.__file__).resolve().parent / "core"
    (d,) = numba_cache.cache_dirs(core)
    stamp = d / ("app_core" + numba_cache.STAMP_SUFFIX)
    if not stamp.exists():
        pytest.skip(f"{d} is not writable: numba caches elsewhere")
    assert stamp.read_text() == numba_cache.sources_digest(core / s for s in app.CORE_KERNEL_SOURCES)
    assert all((core / s).exists() for s in app.CORE_KERNEL_SOURCES)


def test_the_physics_kernel_sources_are_all_there():
    """A renamed kernel module would switch the guard off silently: every listed source exists,
    and every module of sim/physics that compiles a cached kernel is among them."""
    import sim.physics as physics

    here = Path(physics.__file__).resolve().parent
    assert all((here / s).exists() for s in physics.KERNEL_SOURCES), physics.KERNEL_SOURCES
    with_kernels = {f.stem for f in here.glob("*.py") if "cache=True" in f.read_text()}
    assert with_kernels <= set(physics.KERNEL_MODULES), with_kernels - set(physics.KERNEL_MODULES)
    core = Path(app.__file__).resolve().parent / "core"
    assert all(f"{m}.py" in app.CORE_KERNEL_SOURCES for m in app.CORE_KERNEL_MODULES)
    assert {f.name for f in core.glob("*.py") if "register_jitable" in f.read_text()} <= set(app.CORE_KERNEL_SOURCES)
