"""JIT options, defined once for every kernel in adagrid.

``error_model="numpy"`` lets a division by zero give inf instead of raising, as
the DDA set-up for axis-parallel rays relies on.  No ``fastmath``: the
numerical stress suite has to stay green with any flag added here.
"""

JIT = dict(cache=True, nogil=True, error_model="numpy")
#: Kernels that run ``prange`` loops over rays or tiles.
PJIT = dict(JIT, parallel=True)
#: Hot kernels that allocate nothing and return no arrays (primitive tests,
#: traversal): compiled without reference counting.  With it, numba leaves
#: atomic incref/decref pairs around array arguments that its pruning cannot
#: remove once a function branches, and they cost about 10x in the innermost
#: loop (measured on the sphere test).  Never use it on a function that
#: allocates or returns an array.
KERNEL = dict(JIT, _nrt=False)
#: Kernels called per ray or per test (primitive tests, DDA set-up, the
#: traversals, the ray tree): LLVM ``alwaysinline`` into every caller.  A call
#: that passes the Geometry / Accel / Scratch tuples pushes ~10 words per array
#: argument, ~15% of a traced ray, and LLVM's own threshold declines to inline
#: functions of the traversal's size.  ``forceinline`` inlines at LLVM level,
#: so compile time stays as it was (numba's ``inline="always"`` re-lowers the
#: callee's IR at every call site: ~10x the compile time here).  The callers
#: that loop over rays are KERNEL functions too: with reference counting on, a
#: loop body pays atomic increfs for the arrays it touches.
INLINE = dict(KERNEL, forceinline=True)


def _drop_stale_caches() -> None:
    """Delete numba's cached kernels under ``core`` when any core source changed.

    numba checks only the timestamp of the file that defines a cached function,
    so a kernel that inlines a function from another module (every renderer
    and query kernel inlines the traversal) would keep running the old code
    after that module changed.  A fingerprint of every core source file,
    kept beside the caches, catches that.  Only modules that define kernels
    (they import this module) count, so editing plain Python keeps the caches.
    """
    import hashlib
    import os
    from pathlib import Path

    root = Path(__file__).resolve().parent
    try:
        digest = hashlib.sha1()
        for path in sorted(root.rglob("*.py")):
            if "core._jit import" not in path.read_text(encoding="utf-8", errors="replace"):
                continue
            st = path.stat()
            digest.update(f"{path.relative_to(root)}:{st.st_mtime_ns}:{st.st_size};".encode())
        stamp = root / "__pycache__" / "numba-sources.stamp"
        fingerprint = digest.hexdigest()
        if stamp.exists() and stamp.read_text() == fingerprint:
            return
        for pattern in ("*.nbi", "*.nbc"):
            for cached in root.rglob(pattern):
                cached.unlink(missing_ok=True)
        stamp.parent.mkdir(exist_ok=True)
        tmp = stamp.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(fingerprint)
        tmp.replace(stamp)
    except OSError:
        # A read-only install: numba then caches elsewhere, keyed by path.
        pass


_drop_stale_caches()
