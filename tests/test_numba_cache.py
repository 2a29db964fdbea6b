"""The kernels' numba cache folder follows the package's sources (see mrm_cosim._numba_cache)."""

from pathlib import Path

from numba.core import config

import mrm_cosim
from mrm_cosim import _numba_cache


def test_cache_folder_is_keyed_on_the_sources():
    assert Path(config.CACHE_DIR).name == _numba_cache.source_hash()


def test_any_source_edit_changes_the_key(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "plant").mkdir(parents=True)
    (pkg / "a.py").write_text("x = 1\n")
    (pkg / "plant" / "b.py").write_text("y = 2\n")
    h0 = _numba_cache.source_hash(pkg)
    (pkg / "plant" / "b.py").write_text("y = 3\n")  # a callee's file, as dynamics.py for step_io
    assert _numba_cache.source_hash(pkg) != h0


def test_old_folders_are_pruned(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    old = config.CACHE_DIR
    try:
        for i in range(8):
            (tmp_path / f"{i:016d}").mkdir()
        (tmp_path / "users_own_folder").mkdir()  # not a cache key: left alone
        target = _numba_cache.configure()
        kept = [d for d in tmp_path.iterdir() if d.is_dir()]
        assert target in kept and (tmp_path / "users_own_folder") in kept
        assert len(kept) == 2 + _numba_cache._KEEP
    finally:
        config.CACHE_DIR = old
    assert mrm_cosim.__version__
