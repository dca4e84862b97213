"""``seethrough demo``: the paper's Fig. 13 experiment, simulated end to end.

The structure of Fig. 12 / 13 (a) (:func:`seethrough.maps.builtin_map`
``"fig13"``) on a 48 × 48 grid of 0.1 m cells (4.8 m × 4.8 m).  A robot with
the paper's laser (Hokuyo URG: 5.6 m range, readings kept within ±60° as in
Sec. VIII) drives a loop around the structure and then in through the
entrance at the lower right, as far as it gets (to the far end of the hall);
the occupancy grid of its scans gives I_f, I_o, I_u (Fig. 13 b).  Two robots
then make random wireless measurements from the square route around the map
(never both on one side): 18 % of the number of unknown cells, as in Sec.
VIII.  The six panels of Fig. 13 follow: truth, laser only, wireless-only BCS
and TV, integrated BCS (Algorithm 1) and TV (Algorithm 2).

Units.  Obstacle cells attenuate by α = 20 dB/m (0.87 dB per 0.1 m cell
crossed; a 0.3 m wall ≈ 2.6 dB).  The paper's simulations (Sec. VI) use
unit cells and α = 1 with α_th = 0.2 and σ₀ = 0.1; they scale with α and
with the cell size: α_th = 0.2 · α = 4 dB/m, and σ₀ = 0.1 · α · resolution =
0.2 dB (the same noise per wall cell crossed as the paper's σ₀ = 0.1).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from seethrough.cli._types import seed

DEMO_SHAPE = (48, 48)
DEMO_RESOLUTION = 0.1
"""Cell side, metres (grid 4.8 m × 4.8 m; the laser's 5.6 m range spans it)."""
DEMO_ALPHA = 20.0
"""α of obstacle cells, dB per metre."""
DEMO_RATE = 18.0
"""Wireless measurements, percent of the number of unknown cells (Sec. VIII)."""
PAPER_SIGMA0_UNIT = 0.1
"""σ₀ of the paper's noisy simulations (Fig. 7) for α = 1 and unit cells."""

EPILOG = """The output folder has the layout of `seethrough map` (figure.png with the six
panels of Fig. 13, summary.json with every parameter, timing and metric).
The metrics table goes to stdout: NMSE of alpha, misclassified cells overall
and in the hidden part I_u (cells the laser could not decide)."""


def demo_scenario(*, seed: int = 0, slam: bool = False, n_particles: int = 30) -> dict[str, Any]:
    """The demo as a scenario dict (see :mod:`seethrough.scenario`)."""
    ny, nx = DEMO_SHAPE
    width, height = nx * DEMO_RESOLUTION, ny * DEMO_RESOLUTION
    # The fig13 entrance spans u in [10/16, 13/16) of the bottom wall; the hall is
    # v in [2/16, 8/16).  Drive up through the middle of the entrance to the middle of
    # the hall, then along it to its far (left) end.
    x_door = 11.5 / 16 * width
    y_hall = 4.5 / 16 * height
    margin = 1.5 * DEMO_RESOLUTION
    laser: dict[str, Any] = {
        "source": "simulate",
        "waypoints": "perimeter",
        "margin": margin,
        "start": "lower-right",
        "entrance": [[x_door, -margin], [x_door, y_hall], [3.0 / 16 * width, y_hall]],
        "step": 2 * DEMO_RESOLUTION,
        "seed": seed + 1,
        "scanner": {"keep_deg": 60.0},
    }
    if slam:
        laser.update(slam=True, n_particles=n_particles)
    return {
        "name": "fig13-demo" + ("-slam" if slam else ""),
        "description": "Fig. 13 of the paper, simulated: laser + 18% random wireless",
        "grid": {"shape": list(DEMO_SHAPE), "resolution": DEMO_RESOLUTION},
        "truth": {"map": "fig13", "alpha": DEMO_ALPHA},
        "laser": laser,
        "wireless": {
            "source": "simulate",
            "strategy": "random",
            "rate": DEMO_RATE,
            "rate_of": "unknown",
            "sigma0": PAPER_SIGMA0_UNIT * DEMO_ALPHA * DEMO_RESOLUTION,
            "seed": seed + 2,
        },
        "method": {"name": "both", "wireless_only": True,
                   "bcs": {"zeta": "auto", "sigma0": "auto"},
                   "tv": {"constraint": "auto", "nonneg": True}},
    }


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="the paper's Fig. 13: laser + wireless see-through mapping, simulated",
        description=(
            "Simulate the experiment of Fig. 13: laser occupancy grid from outside the "
            "structure and through its entrance, random wireless measurements (18 % of the "
            "unknown part), and the six maps (truth, laser only, wireless-only BCS and TV, "
            "integrated BCS and TV) with their errors."
        ),
        epilog=EPILOG,
    )
    p.add_argument("--out", default="demo-out", help="output folder (default: demo-out)")
    p.add_argument("--force", action="store_true", help="replace an existing output folder")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.add_argument("--seed", type=seed, default=0, help="random seed (default: 0)")
    p.add_argument("--slam", action="store_true",
                   help="map with unknown poses: drifting odometry + particle-filter SLAM")
    p.add_argument("--particles", type=int, default=30,
                   help="SLAM particles with --slam (default: 30)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from seethrough.pipeline import metrics_table, run_scenario

    sc = demo_scenario(seed=args.seed, slam=args.slam, n_particles=args.particles)
    res = run_scenario(sc, args.out, force=args.force, progress=not args.quiet)
    print(metrics_table(res), file=sys.stdout)
    verdict = claim_holds(res)
    for method, (ok, integ, wl) in verdict.items():
        word = "fewer" if ok else "NOT fewer"
        print(f"integrated {method.upper()}: {integ} hidden cells wrong, {word} than "
              f"wireless-only ({wl})", file=sys.stdout)
    if args.slam:
        _compare_with_known_poses(args, res)
    print(f"wrote {res.out}", file=sys.stdout)
    return 0


def slam_comparison(known: Any, slam: Any) -> Any:
    """Metrics of the SLAM run beside the known-pose run, one row per map (a DataFrame)."""
    import pandas as pd

    rows = []
    for label in ("laser", "bcs_wireless", "tv_wireless", "bcs", "tv"):
        if label not in known.metrics or label not in slam.metrics:
            continue
        row: dict[str, Any] = {"map": label}
        for tag, res in (("known", known), ("slam", slam)):
            mt = res.metrics[label]
            row[f"nmse_{tag}"] = mt.get("nmse")
            row[f"wrong_{tag}"] = mt["misclassified"]
            row[f"wrong_in_I_u_{tag}"] = mt["hidden_misclassified"]
        rows.append(row)
    return pd.DataFrame(rows)


def _compare_with_known_poses(args: argparse.Namespace, res: Any) -> None:
    """Run the same scenario with known poses and report both side by side."""
    from seethrough.outputs import atomic_file
    from seethrough.pipeline import compute_scenario

    known = compute_scenario(demo_scenario(seed=args.seed, slam=False), progress=False)
    table = slam_comparison(known, res)
    print("\nSLAM (unknown poses) beside known poses:", file=sys.stdout)
    print(table.to_string(index=False, float_format=lambda v: f"{v:.3f}"), file=sys.stdout)
    laser = res.summary.get("laser", {}) if isinstance(res.summary, dict) else {}
    if "pose_error_mean" in laser:
        print(f"SLAM pose error: mean {laser['pose_error_mean']:.3f} m, max "
              f"{laser['pose_error_max']:.3f} m", file=sys.stdout)
    if res.out is not None:
        with atomic_file(res.out / "slam_vs_known.csv", force=True) as tmp:
            table.to_csv(tmp, index=False)


def claim_holds(res: Any) -> dict[str, tuple[bool, int, int]]:
    """For each method: (integrated < wireless-only in I_u, integrated, wireless-only)."""
    out = {}
    for method in ("bcs", "tv"):
        wl = f"{method}_wireless"
        if method in res.metrics and wl in res.metrics:
            a = res.metrics[method]["hidden_misclassified"]
            b = res.metrics[wl]["hidden_misclassified"]
            out[method] = (a < b, a, b)
    return out
