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
#: that passes the Geometry / AccelArrays / Scratch tuples pushes ~10 words per array
#: argument, ~15% of a traced ray, and LLVM's own threshold declines to inline
#: functions of the traversal's size.  ``forceinline`` inlines at LLVM level,
#: so compile time stays as it was (numba's ``inline="always"`` re-lowers the
#: callee's IR at every call site: ~10x the compile time here).  The callers
#: that loop over rays are KERNEL functions too: with reference counting on, a
#: loop body pays atomic increfs for the arrays it touches.
INLINE = dict(KERNEL, forceinline=True)


def kernel_sources(root) -> list:
    """The source files numba's cached kernels depend on: every module under
    ``root`` (the ``core`` folder) that defines kernels (imports this module),
    and every core module those import, transitively.  A kernel bakes in the
    constants it reads from other modules (``core.accel.layout.STACK``, the
    stats slots, the camera and material columns), so those files count as
    much as the kernel's own."""
    import ast
    from pathlib import Path

    root = Path(root)
    package = root.name

    def imports(path: Path) -> set:
        found = set()
        try:
            tree = ast.parse(path.read_text(encoding="utf-8", errors="replace"))
        except SyntaxError:
            return found
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            for name in names:
                parts = name.split(".")
                if parts[0] != package:
                    continue
                base = root.joinpath(*parts[1:])
                for candidate in (base.with_suffix(".py"), base / "__init__.py"):
                    if candidate.is_file():
                        found.add(candidate)
        return found

    todo = [p for p in sorted(root.rglob("*.py"))
            if f"{package}._jit import" in p.read_text(encoding="utf-8", errors="replace")]
    seen = set(todo)
    while todo:
        for dep in imports(todo.pop()):
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    return sorted(seen)


def sources_fingerprint(root) -> str:
    """SHA-1 over the path, modification time and size of every kernel_sources file."""
    import hashlib
    from pathlib import Path

    root = Path(root)
    digest = hashlib.sha1()
    for path in kernel_sources(root):
        st = path.stat()
        digest.update(f"{path.relative_to(root)}:{st.st_mtime_ns}:{st.st_size};".encode())
    return digest.hexdigest()


def _drop_stale_caches(root=None) -> bool:
    """Delete numba's cached kernels under ``root`` (default: ``core``) when a
    file they depend on changed; True when it deleted them.

    numba checks only the timestamp of the file that defines a cached function,
    so a kernel that inlines a function from another module (every renderer
    and query kernel inlines the traversal), or reads another module's
    constant, would keep running the old code after that module changed.  A
    fingerprint of ``kernel_sources``, kept beside the caches, catches that;
    editing a module no kernel depends on (a CLI, the bench) keeps them.
    """
    import os
    from pathlib import Path

    root = Path(root) if root is not None else Path(__file__).resolve().parent
    try:
        fingerprint = sources_fingerprint(root)
        stamp = root / "__pycache__" / "numba-sources.stamp"
        if stamp.exists() and stamp.read_text() == fingerprint:
            return False
        for pattern in ("*.nbi", "*.nbc"):
            for cached in root.rglob(pattern):
                cached.unlink(missing_ok=True)
        stamp.parent.mkdir(exist_ok=True)
        tmp = stamp.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(fingerprint)
        tmp.replace(stamp)
        return True
    except OSError:
        # A read-only install: numba then caches elsewhere, keyed by path.
        return False


_drop_stale_caches()
