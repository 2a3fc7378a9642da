"""The bench's PNG plots (matplotlib, the ``adagrid[bench]`` extra, imported
lazily with the Agg backend so no display is needed):

- ``throughput.png``: primary Mrays/s per thread per accel per scene;
- ``gains.png``: each accel's speed over the regular n^(1/3) grid;
- ``scaling.png``: build seconds and microseconds per ray against primitives,
  log-log, one line per (family, accel), fitted exponents in the legend;
- ``error_<scene>.png``: error against run time, one line per method, when
  error curves were measured.

``make_plots(result, out_dir)`` writes the ones the result has data for and
returns their file names; ``plots_status()`` says whether matplotlib is there.
"""

from __future__ import annotations

from pathlib import Path

INSTALL_HINT = "pip install 'adagrid[bench]'"


def plots_status() -> tuple[bool, str]:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False, f"matplotlib not installed; {INSTALL_HINT} for the plots"
    return True, "matplotlib " + matplotlib.__version__


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _bars(plt, scenes, labels, value, ylabel, title, path, log=False):
    import numpy as np

    fig, ax = plt.subplots(figsize=(max(6, 1.6 * len(scenes) + 3), 4.2))
    width = 0.8 / max(len(labels), 1)
    x = np.arange(len(scenes))
    for j, label in enumerate(labels):
        ys = [value(t, label) for t in scenes]
        ax.bar(x + (j - (len(labels) - 1) / 2) * width, [0 if y is None else y for y in ys], width, label=label)
    ax.set_xticks(x, [t["scene"] for t in scenes])
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    if log:
        ax.set_yscale("log")
        ax.axhline(1.0, color="k", lw=0.8)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _row(table, label):
    return next((r for r in table["rows"] if r["label"] == label), None)


def plot_throughput(result: dict, path) -> Path:
    plt = _pyplot()
    scenes = result["scenes"]
    threads = result["config"]["threads"]
    labels = [r["label"] for r in scenes[0]["rows"]] + ["embree"]

    def value(t, label):
        if label == "embree":
            e = t.get("embree") or {}
            return e["primary_mrays_s"]["median"] if "primary_mrays_s" in e else None
        r = _row(t, label)
        return None if r is None else r["primary_mrays_s"]["median"] / threads

    _bars(plt, scenes, labels, value, "primary Mrays/s per thread", "Primary-ray throughput (median)", path)
    return Path(path)


def plot_gains(result: dict, path) -> Path:
    plt = _pyplot()
    scenes = result["scenes"]
    labels = [r["label"] for r in scenes[0]["rows"]]

    def value(t, label):
        r = _row(t, label)
        return None if r is None else r.get("vs_regular")

    _bars(plt, scenes, labels, value, "speed / regular n^(1/3) grid", "Gain factors (primary rays)", path, log=True)
    return Path(path)


def plot_scaling(scaling: dict, path) -> Path:
    plt = _pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.5))
    fit = {(f["family"], f["label"]): f for f in scaling["fits"]}
    keys = sorted({(p["family"], p["label"]) for p in scaling["points"]})
    for family, label in keys:
        ps = sorted((p for p in scaling["points"] if p["family"] == family and p["label"] == label),
                    key=lambda p: p["n_prims"])
        n = [p["n_prims"] for p in ps]
        f = fit[(family, label)]
        style = "-o" if family == "teapot" else "--s"
        kb = "n/a" if f["build_exponent"] is None else f"{f['build_exponent']:.2f}"
        kr = "n/a" if f["ray_exponent"] is None else f"{f['ray_exponent']:.2f}"
        a.plot(n, [p["build_s"]["median"] for p in ps], style, label=f"{family} {label} (k={kb})")
        b.plot(n, [p["us_per_ray"] for p in ps], style, label=f"{family} {label} (k={kr})")
    for ax, yl in ((a, "build seconds"), (b, "microseconds per primary ray")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("primitives")
        ax.set_ylabel(yl)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    a.set_title("Build time")
    b.set_title("Time per ray")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_error_time(scene: str, curves: dict, path) -> Path:
    """``curves``: method -> list of points with "seconds" and "rmse" (as
    core.bench.error's curves give them)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for method, pts in curves.items():
        pts = sorted(pts, key=lambda p: p["seconds"])
        ax.plot([p["seconds"] for p in pts], [max(p["rmse"], 1e-12) for p in pts], "-o", label=method)
    ax.set_xlabel("run time, s (median)")
    ax.set_ylabel("RMSE (linear RGB)")
    ax.set_yscale("log")
    ax.set_title(f"Error against run time: {scene}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def make_plots(result: dict, out_dir) -> list[str]:
    """Write every plot ``result`` has data for under ``out_dir``; returns
    the file names written (empty when matplotlib is absent)."""
    ok, _ = plots_status()
    if not ok:
        return []
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = []
    if result.get("scenes"):
        plot_throughput(result, out / "throughput.png")
        plot_gains(result, out / "gains.png")
        names += ["throughput.png", "gains.png"]
    if result.get("scaling") and result["scaling"]["points"]:
        plot_scaling(result["scaling"], out / "scaling.png")
        names.append("scaling.png")
    for scene, curves in ((result.get("error_curves") or {}).get("curves") or {}).items():
        name = f"error_{scene}.png"
        plot_error_time(scene, curves, out / name)
        names.append(name)
    return names
