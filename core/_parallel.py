"""How a batch of rays or lattice points is spread over numba's threads: the
one schedule every parallel kernel uses (the render, sampling and query
kernels).

A batch of ``n`` items is cut into chunks of ``chunk`` consecutive items, and
one ``prange`` iteration per *worker* (``workers`` <= numba's thread count)
takes chunks ``w, w + workers, w + 2 workers, ...``::

    for w in prange(workers):
        scratch = ...                      # once per worker, not per chunk
        for c in range(w, n_chunks, workers):
            trace items [c * chunk, min(n, (c + 1) * chunk))

numba's ``prange`` hands each thread one contiguous block of iterations, so
chunks taken in order would give one thread the image's silhouette and the
other its background.  Dealt round-robin in small chunks, neighbouring chunks
(which cost about the same) go to different threads, and every thread ends
within about one chunk of the others.  Each worker allocates its traversal
scratch once.  No result depends on the schedule: every item is computed
alone, and counts are integers summed over workers.

The Python side asks ``schedule(n, width)`` for the chunk size and the zeroed
per-worker counts array every kernel takes; the kernels read the worker count
from that array's rows, and a single row runs the serial worker alone (no
parallel launch).
"""

from __future__ import annotations

import numba
import numpy as np

#: Fewest items per chunk: below this a chunk's loop set-up starts to show.
MIN_CHUNK = 32
#: Chunks per worker aimed for: enough that the last chunk of one thread is a
#: small part of its share, few enough that their set-up stays negligible.
CHUNKS_PER_WORKER = 32
#: Most items per chunk, so a huge batch still deals out fine-grained work.
MAX_CHUNK = 1024


def split(n: int, threads: int | None = None) -> tuple[int, int]:
    """``(chunk, workers)`` for a batch of ``n`` items over ``threads`` threads
    (default: numba's current count): ``workers`` = min(threads, the number of
    chunks), 0 when n is 0.  The kernels derive the chunk count themselves."""
    threads = numba.get_num_threads() if threads is None else int(threads)
    if n <= 0:
        return MIN_CHUNK, 0
    chunk = min(MAX_CHUNK, max(MIN_CHUNK, -(-n // (CHUNKS_PER_WORKER * max(1, threads)))))
    return chunk, max(1, min(threads, -(-n // chunk)))


def schedule(n: int, width: int, *, serial_below: int = 0, multiple: int = 1) -> tuple[int, np.ndarray]:
    """``(chunk, counts)`` for a batch of ``n`` items: ``split``'s chunk over
    numba's current thread count (one thread when ``n < serial_below``),
    rounded up to a ``multiple`` (the packet width of kernels that trace
    packets of consecutive items, so the packets do not depend on the
    schedule), and the zeroed int64 (workers, width) array of per-worker
    counts that the kernels fill and the caller sums over axis 0."""
    chunk, workers = split(n, 1 if n < serial_below else None)
    chunk = -(-chunk // multiple) * multiple
    return chunk, np.zeros((max(0, min(workers, -(-n // chunk))), width), np.int64)
