"""``sbc_cli.memory``: the CLI's malloc settings and the background heap prefault.

Both change the whole process, so each check runs in a fresh interpreter."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc and madvise")


def run(code: str) -> list[str]:
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, check=True)
    return out.stdout.split()


def populate_supported() -> bool:
    """Whether this kernel has madvise(MADV_POPULATE_WRITE) (Linux >= 5.14)."""
    import ctypes
    import mmap

    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    libc.madvise.argtypes = (ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int)
    m = mmap.mmap(-1, 1 << 16)
    try:
        return libc.madvise(ctypes.addressof(ctypes.c_char.from_buffer(m)), 1 << 16, 23) == 0
    finally:
        m.close()


def test_prefault_needs_the_kept_heap():
    """Without keep_freed_memory (large arrays mmap'ed, freed memory unmapped) nothing is done."""
    assert run("""
        from sbc_cli.memory import prefault_heap
        print(prefault_heap(64 << 20))
    """) == ["None"]


@linux_only
def test_prefaulted_heap_takes_no_page_faults():
    """An array allocated after the prefault finds its pages mapped: filling it faults no page
    (without the prefault, a 64 MiB fill faults hundreds)."""
    code = """
        import resource, sys, numpy as np
        from sbc_cli.memory import keep_freed_memory, prefault_heap
        assert keep_freed_memory()
        faults = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        if sys.argv[1:] == ["prefault"]:
            prefault_heap(80 << 20).join()
        before = faults()
        a = np.empty(8 << 20)
        a.fill(1.0)
        print(faults() - before)
    """
    plain = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, check=True)
    warm = subprocess.run([sys.executable, "-c", textwrap.dedent(code), "prefault"], capture_output=True, text=True,
                          check=True)  # fmt: skip
    if not populate_supported():
        pytest.skip("madvise(MADV_POPULATE_WRITE) needs Linux >= 5.14")
    if int(plain.stdout) < 32:  # a kernel that maps the pages some other way: nothing to compare
        pytest.skip(f"a plain 64 MiB fill faulted only {plain.stdout.strip()} pages")
    assert int(warm.stdout) <= 2, (plain.stdout, warm.stdout)


@linux_only
def test_prefault_keeps_what_is_written_meanwhile():
    """Arrays put in the block while the thread populates it keep their contents
    (MADV_POPULATE_WRITE maps pages; it never writes to them)."""
    out = run("""
        import numpy as np
        from sbc_cli.memory import keep_freed_memory, prefault_heap
        assert keep_freed_memory()
        thread = prefault_heap(256 << 20)
        arrays = [np.full(1 << 20, float(k)) for k in range(24)]  # 8 MiB each, inside the block
        thread.join()
        print(all((a == k).all() for k, a in enumerate(arrays)))
    """)
    assert out == ["True"]
