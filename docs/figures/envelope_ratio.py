"""rho_true / rho_hull over the sphere of directions: docs/figures/envelope_ratio.png, and the physical
limit of docs/steering_benchmark.md (the fraction of directions in which a request held exactly can reach
95 % of the hull's distance).

    python docs/figures/envelope_ratio.py [--step 4] [--samples 2000]     # from the project root, in its venv

rho_true is cmgphysics.envelope.radial_extent (the largest momentum the array holds on the ray), rho_hull
cmgphysics.singularity.hull_radial_extent (the convex hull's distance), h = 1 N.m.s per wheel.  The map is
computed on a latitude-longitude grid of STEP deg over one period of each array's symmetry and repeated: a
set of circles is symmetric through the origin (rho(-d) = rho(d)), an n-CMG pyramid turned by 360/n deg
about z is itself, and the roof is mirror-symmetric in x and in y (its gimbal axes lie in the y-z plane at
-skew, 0, +skew from z).  The limit is counted over SAMPLES directions drawn uniformly on the sphere
(seed 25), with its 95 % Wilson interval.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

#: (key, longitude period in deg) of each array mapped; the roof's quadrant is mirrored, not turned
ARRAYS = (("pyramid4", 90.0), ("pyramid6", 60.0), ("roof6", 90.0))


def ratio_map(array, lat, lon, period, mirror):
    """The ratio on the grid lat x lon (deg), computed for lon in [0, period) (mirror: [0, period]) and
    repeated by turns of period (mirror: by reflections in the longitudes 0 and period)."""
    from cmgphysics.envelope import hull_ratio
    base = lon[lon <= period + 1e-9] if mirror else lon[lon < period - 1e-9]
    out = np.empty((len(lat), len(base)))
    for i, la in enumerate(np.radians(lat)):
        for j, lo in enumerate(np.radians(base)):
            out[i, j] = hull_ratio(array, [math.cos(la) * math.cos(lo), math.cos(la) * math.sin(lo), math.sin(la)])
    full = np.empty((len(lat), len(lon)))
    for j, lo in enumerate(lon):
        x = lo % (2 * period) if mirror else lo % period
        if mirror and x >= period:          # mirrored: longitude 2 period - x
            x = 2 * period - x
        full[:, j] = out[:, int(np.argmin(np.abs(base - x)))]
    return full


def axes_lat_lon(array):
    g = np.hstack([array.axes, -array.axes])
    return np.degrees(np.arcsin(np.clip(g[2], -1, 1))), np.degrees(np.arctan2(g[1], g[0])) % 360.0


def main(argv=None) -> int:
    from cmgphysics.envelope import hull_ratio
    from cmgphysics.kinematics import GEOMETRIES
    from cmgphysics.thresholds import GOAL_REACH
    from orchestrator.report import fraction_text
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--step", type=float, default=4.0, help="grid step, deg")
    p.add_argument("--samples", type=int, default=2000, help="random directions for the limit")
    args = p.parse_args(argv)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    lat = np.arange(-90.0, 90.0 + 1e-9, args.step)
    lon = np.arange(0.0, 360.0, args.step)
    fig, axes = plt.subplots(len(ARRAYS), 1, figsize=(7.2, 9.6))
    for ax, (key, period) in zip(axes, ARRAYS):
        arr = GEOMETRIES[key].array(1.0)
        R = ratio_map(arr, lat, lon, period, mirror=key.startswith("roof"))
        im = ax.pcolormesh(lon, lat, R, shading="nearest", vmin=0.88, vmax=1.0, cmap="viridis")
        ax.contour(lon, lat, R, levels=[GOAL_REACH], colors="w", linewidths=0.8)
        gla, glo = axes_lat_lon(arr)
        ax.plot(glo, gla, "r+", ms=9, mew=1.5, label="gimbal axes +-g_i")
        ax.set_title(f"{arr.name}: rho_true / rho_hull (min {R.min():.3f}; white: {GOAL_REACH})", fontsize=9)
        ax.set_ylabel("latitude (deg)")
        ax.set_xlim(0, 360 - args.step)
        fig.colorbar(im, ax=ax, fraction=0.04)
    axes[0].legend(fontsize=7, loc="lower right")
    axes[-1].set_xlabel("longitude (deg) of the direction d (body axes; z up)")
    fig.suptitle("The envelope's distance along d over the convex hull's, h = 1 N.m.s per wheel", fontsize=10)
    fig.tight_layout()
    path = ROOT / "docs" / "figures" / "envelope_ratio.png"
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")
    arr = GEOMETRIES["pyramid4"].array(1.0)
    d = np.random.default_rng(25).standard_normal((args.samples, 3))
    ratios = np.array([hull_ratio(arr, x) for x in d])
    for level in (0.999, 0.99, GOAL_REACH):
        print(f"pyramid4, {args.samples} uniform directions: rho_true >= {level} rho_hull in "
              f"{fraction_text(int(np.sum(ratios >= level)), len(ratios))}")
    print(f"min ratio {ratios.min():.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
