"""numba's kernel cache is dropped when any source of the packages changed since the last check.

numba keys a cached kernel on its own file only, so a kernel calling an edited kernel of another
file would load stale machine code (``safety_filter.kernel_cache``).
"""

import os

from safety_filter.kernel_cache import cache_files, drop_stale_kernel_caches, sources_fingerprint


def _package(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "__pycache__").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "callee.py").write_text("X = 1\n")
    (pkg / "caller.py").write_text("Y = 2\n")
    return pkg


def _cached(pkg, name="caller.f-1.py311.nbi"):
    path = pkg / "__pycache__" / name
    path.write_bytes(b"index")
    return path


def test_unchanged_sources_keep_the_cache_and_an_edited_callee_drops_it(tmp_path):
    pkg = _package(tmp_path)
    stamp = tmp_path / "stamp"
    # No record yet but cache files exist (made by a version that did not check): dropped.
    first = _cached(pkg)
    assert drop_stale_kernel_caches([pkg], stamp) and not first.exists()
    kept = _cached(pkg, "caller.f-1.py311.1.nbc")
    assert not drop_stale_kernel_caches([pkg], stamp) and kept.exists()  # nothing changed
    # The callee's file is edited (its caller's file is not): every cache file goes.
    stat = os.stat(pkg / "callee.py")
    (pkg / "callee.py").write_text("X = 3\n")
    os.utime(pkg / "callee.py", ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000))
    assert drop_stale_kernel_caches([pkg], stamp) and cache_files([pkg]) == []
    assert stamp.read_text().strip() == sources_fingerprint([pkg])


def test_the_fingerprint_sees_size_mtime_and_new_files_but_not_the_cache(tmp_path):
    pkg = _package(tmp_path)
    before = sources_fingerprint([pkg])
    _cached(pkg)
    (pkg / "notes.txt").write_text("not a source")
    assert sources_fingerprint([pkg]) == before
    (pkg / "new.py").write_text("")
    assert sources_fingerprint([pkg]) != before


def test_an_unwritable_stamp_is_no_error(tmp_path):
    pkg = _package(tmp_path)
    blocker = tmp_path / "file"
    blocker.write_text("")
    # The stamp's folder cannot be made (a file is in the way): the check gives up quietly.
    assert drop_stale_kernel_caches([pkg], blocker / "sub" / "stamp") is False
