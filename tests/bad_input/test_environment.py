"""Unprivileged users and the environment: a read-only install, numba's cache folder."""


def test_a_read_only_install_gets_a_writable_numba_cache(tmp_path, monkeypatch):
    """Where the kernels' source folder cannot hold numba's cache, the user's cache folder is used, else a
    temporary one; a NUMBA_CACHE_DIR the user set is kept."""
    import os

    from reach.numba_cache import choose_numba_cache

    src = tmp_path / "site" / "reach"
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    read_only = {src / "__pycache__"}
    got = choose_numba_cache(src, writable=lambda p: p not in read_only)
    assert got == str(tmp_path / "xdg" / "reach-contingency" / "numba") == os.environ["NUMBA_CACHE_DIR"]
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    read_only.add(tmp_path / "xdg" / "reach-contingency" / "numba")  # no writable home cache either
    got = choose_numba_cache(src, writable=lambda p: p not in read_only)
    assert got is not None and "reach-contingency-numba" in got
    assert choose_numba_cache(src, writable=lambda p: True) is None  # the user's choice stays
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    assert choose_numba_cache(src, writable=lambda p: True) is None  # the source folder works
    assert "NUMBA_CACHE_DIR" not in os.environ
