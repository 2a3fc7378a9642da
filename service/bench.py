"""Parallel efficiency of the embedded service: the same render on an
embedded executor with 1 thread and with N.

    python -m service.bench [--dir ../shared/spd] [--scenes teapot,balls] [--threads N] [--repeats 5]

Two in-process services (no Redis: the embedded executor, ``Settings.threads``
1 and N) get the same upload; after a first render that builds the accel
in each, every pair renders the scene's own 512 x 512 view (64-pixel tiles,
``center`` and ``corners``) on both, alternating ``core.bench``'s
BEST_OF times, and takes each side's fastest render (``timings.total_s``:
request to stitched PNG; core.bench.best_of_alternating).  The table
gives the median of t(1) / t(N) over the pairs (core.bench.speedup_table).
It lives beside the service because it runs one (core may not import service).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


#: Status polling interval: a poll takes CPU from the tiles (at 2 ms it cost 2
#: threads a fifth of their speedup), and total_s does not depend on it.
POLL_S = 0.05


def _render(client, sid: str, body: dict) -> float:
    rid = client.post(f"/v1/scenes/{sid}/renders", json=body).json()["render_id"]
    while True:
        state = client.get(f"/v1/renders/{rid}").json()
        if state["status"] in ("done", "failed", "cancelled"):
            if state["status"] != "done":
                raise RuntimeError(f"render {rid} {state['status']}: {state.get('error')}")
            return float(state["timings"]["total_s"])  # created -> finished: not the polling's
        time.sleep(POLL_S)


def main(argv=None) -> int:
    import numba
    from fastapi.testclient import TestClient

    from core.bench import BEST_OF, SAMPLINGS, best_of_alternating, speedup_row, speedup_table
    from service.main import create_app
    from service.settings import Settings

    ap = argparse.ArgumentParser(prog="python -m service.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--dir", default="../shared/spd")
    ap.add_argument("--scenes", default="teapot,balls,tetra")
    ap.add_argument("--threads", type=int, default=numba.config.NUMBA_NUM_THREADS)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--tile", type=int, default=64)
    args = ap.parse_args(argv)
    clients = {n: TestClient(create_app(Settings(redis_url=None, threads=n))) for n in (1, args.threads)}
    rows = []
    try:
        for c in clients.values():
            c.__enter__()
        for name in args.scenes.split(","):
            data = (Path(args.dir) / f"{name}.nff").read_bytes()
            sids = {n: c.post(f"/v1/scenes?filename={name}.nff", content=data).json()["scene_id"]
                    for n, c in clients.items()}
            for sampling in SAMPLINGS:
                body = {"sampling": sampling, "tile_size": args.tile}
                for n, c in clients.items():
                    _render(c, sids[n], body)  # build the accel, compile the kernels
                runs = {n: (lambda c=c, sid=sids[n]: _render(c, sid, body)) for n, c in clients.items()}
                pairs = [(took[1], took[args.threads]) for took in best_of_alternating(runs, args.repeats, BEST_OF)]
                rows.append(speedup_row(f"embedded service {name} {sampling}, {args.tile}px tiles", pairs, args.threads))
                print(f"  {name} {sampling}: done", file=sys.stderr, flush=True)
    finally:
        for c in clients.values():
            c.__exit__(None, None, None)
    print(speedup_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
