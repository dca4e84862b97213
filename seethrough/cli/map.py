"""``seethrough map``: integrated see-through mapping (Algorithms 1 and 2) of a scenario.

Two forms::

    seethrough map SCENARIO.yaml [--out OUT] [--force] [--quiet]
    seethrough map --measurements M.csv --baseline B.csv --grid NY,NX,RES[,X0,Y0] \\
                   --method tv|bcs|both --out OUT [--alpha-th A] [--sigma0 S] ...

The first runs a scenario file (:mod:`seethrough.scenario`); the second maps
measured RSSI centred with an empty-scene baseline (or a path-loss model),
without a laser map unless ``--laser-map`` names a ROS map.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from seethrough.cli._types import positive

EPILOG = """examples:
  seethrough map scenario.yaml --out run1
  seethrough map --measurements meas.csv --baseline empty.csv --grid 48,48,0.1 \\
      --method tv --sigma0 0.7 --alpha-th 4 --out real-tv
  seethrough map --measurements meas.csv --K -30 --eta 2 --grid 64,64,1 --method both \\
      --sigma0 0.5 --alpha-th 0.2 --out run2 --force

Output folder: <label>/map.npy (0/1 uint8), <label>/alpha.npy, bcs*/variance.npy,
<label>/map.yaml + map.pgm (ROS map), laser/, measurements.csv, figure.png,
summary.json; labels bcs, tv (integrated with the laser map) and bcs_wireless,
tv_wireless (wireless only). It is written to a temporary folder and renamed at
the end; an existing folder is kept unless --force is given.
"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "map",
        help="see-through map from laser + wireless measurements (Algorithms 1, 2)",
        description=(
            "Build a see-through obstacle map: the laser occupancy grid fixes the free "
            "and occupied cells, BCS (Algorithm 1) and/or TV (Algorithm 2) estimate the "
            "unknown ones from wireless RSSI. Give a scenario file, or measured RSSI "
            "with --measurements and --grid."
        ),
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("scenario", nargs="?", default=None, metavar="SCENARIO.yaml",
                   help="scenario file (see seethrough.scenario)")
    p.add_argument("--out", default=None, metavar="OUT",
                   help="output folder (default for a scenario: ./<scenario name>-out)")
    p.add_argument("--force", action="store_true", help="replace an existing output folder")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    real = p.add_argument_group("measured data without a scenario file")
    real.add_argument("--measurements", default=None, metavar="M.csv",
                      help="measurement CSV (tx_x, tx_y, rx_x, rx_y, rssi)")
    real.add_argument("--baseline", default=None, metavar="B.csv",
                      help="empty-scene measurements of the same links (per-link centring)")
    real.add_argument("--los", default=None, metavar="L.csv",
                      help="line-of-sight links to fit the path loss K, eta")
    real.add_argument("--K", type=float, default=None, dest="K",
                      help="path-loss constant K, dBm at 1 m (with --eta)")
    real.add_argument("--eta", type=positive, default=None, help="path-loss exponent")
    real.add_argument("--grid", default=None, metavar="NY,NX,RES[,X0,Y0]",
                      help="grid shape, cell size (m) and lower-left corner (m)")
    real.add_argument("--laser-map", default=None, metavar="MAP.yaml",
                      help="a ROS map_server map to fuse (default: wireless only)")
    real.add_argument("--method", choices=("bcs", "tv", "both"), default="tv",
                      help="estimator (default: tv)")
    real.add_argument("--alpha-th", type=float, default=None,
                      help="threshold alpha_th, dB/m (default: 7, the paper's real-data value)")
    real.add_argument("--sigma0", type=float, default=None,
                      help="noise sigma0 of the centred RSSI, dB: BCS's sigma_init,comm and "
                           "the TV ball radius sigma0*sqrt(m + 2 sqrt(2m)) (BCS default: "
                           "10.34, the paper's; TV needs it, or --eps / --mu)")
    real.add_argument("--zeta", type=float, default=None,
                      help="BCS correlation length, m (default: Eq. 12 on the sample maps)")
    real.add_argument("--tv-constraint", choices=("penalty", "ball"), default=None,
                      help="TV data term (default: ball with --sigma0 or --eps, "
                           "penalty with only --mu)")
    real.add_argument("--mu", type=float, default=None,
                      help="TV penalty weight: min TV + (mu/2)||A alpha - y||^2")
    real.add_argument("--eps", type=float, default=None, help="TV ball radius")
    p.set_defaults(func=run)


def parse_grid(text: str) -> dict[str, Any]:
    """``NY,NX,RES[,X0,Y0]`` → the scenario's grid section."""
    parts = [s.strip() for s in str(text).split(",")]
    try:
        if len(parts) not in (3, 5):
            raise ValueError
        ny, nx = int(parts[0]), int(parts[1])
        vals = [float(v) for v in parts[2:]]
    except ValueError:
        msg = f"--grid: expected NY,NX,RESOLUTION[,X0,Y0] (e.g. 48,48,0.1), got {text!r}"
        raise ValueError(msg) from None
    grid: dict[str, Any] = {"shape": [ny, nx], "resolution": vals[0]}
    if len(vals) == 3:
        grid["origin"] = [vals[1], vals[2]]
    return grid


_REAL_ONLY = ("measurements", "baseline", "los", "K", "eta", "grid", "laser_map", "alpha_th",
              "sigma0", "zeta", "tv_constraint", "mu", "eps")


_FLAG_OF_FIELD = {
    "grid": "--grid", "grid.shape": "--grid", "grid.resolution": "--grid",
    "grid.origin": "--grid", "calibration.sigma0": "--sigma0", "calibration.K": "--K",
    "calibration.eta": "--eta", "calibration.baseline": "--baseline",
    "calibration.los": "--los", "method.bcs.zeta": "--zeta", "method.tv.eps": "--eps",
    "method.tv.mu": "--mu", "method.alpha_th": "--alpha-th", "laser.path": "--laser-map",
    "wireless.measurements": "--measurements",
}
"""Scenario fields and the flags of the measured-data form that set them."""


def real_data_scenario(args: argparse.Namespace) -> dict[str, Any]:
    """The scenario (as a dict, paths absolute) of the measured-data form."""
    if args.grid is None:
        msg = "--grid: required with --measurements (NY,NX,RESOLUTION[,X0,Y0])"
        raise ValueError(msg)
    grid = parse_grid(args.grid)
    cal: dict[str, Any] = {}
    if args.baseline is not None:
        cal["baseline"] = str(Path(args.baseline).resolve())
    if args.los is not None:
        cal["los"] = str(Path(args.los).resolve())
    if args.K is not None or args.eta is not None:
        cal.update({k: v for k, v in (("K", args.K), ("eta", args.eta)) if v is not None})
    if args.sigma0 is not None:
        cal["sigma0"] = args.sigma0
    bcs: dict[str, Any] = {}
    if args.zeta is not None:
        bcs["zeta"] = args.zeta
    tv: dict[str, Any] = {"nonneg": True}
    if args.method in ("tv", "both"):
        if args.tv_constraint == "penalty" and args.mu is None:
            msg = "--mu: required with --tv-constraint penalty"
            raise ValueError(msg)
        if args.sigma0 is None and args.eps is None and args.mu is None:
            msg = ("--sigma0: TV on measured data needs the noise level (--sigma0 in dB), "
                   "or --eps (ball radius) or --mu (penalty weight)")
            raise ValueError(msg)
        if args.tv_constraint is not None:
            tv["constraint"] = args.tv_constraint
        elif args.sigma0 is None and args.eps is None:
            tv["constraint"] = "penalty"
        else:
            tv["constraint"] = "ball"
    if args.mu is not None:
        tv["mu"] = args.mu
    if args.eps is not None:
        tv["eps"] = args.eps
    method: dict[str, Any] = {"name": args.method, "wireless_only": False, "bcs": bcs, "tv": tv}
    if args.alpha_th is not None:
        method["alpha_th"] = args.alpha_th
    laser: dict[str, Any] = {"source": "none"}
    if args.laser_map is not None:
        laser = {"source": "ros", "path": str(Path(args.laser_map).resolve())}
    return {
        "name": Path(args.measurements).stem,
        "grid": grid,
        "laser": laser,
        "wireless": {"source": "csv", "measurements": str(Path(args.measurements).resolve())},
        "calibration": cal,
        "method": method,
    }


def run(args: argparse.Namespace) -> int:
    from seethrough.pipeline import run_scenario
    from seethrough.scenario import load_scenario

    given_real = [k for k in _REAL_ONLY if getattr(args, k, None) is not None]
    if args.scenario is not None:
        if given_real:
            opt = "--" + given_real[0].replace("_", "-")
            msg = f"{opt}: not used with a scenario file (put it in the scenario)"
            raise ValueError(msg)
        sc = load_scenario(args.scenario)
        out = Path(args.out) if args.out is not None else Path(f"{sc.name}-out")
    else:
        if args.measurements is None:
            msg = "give a SCENARIO.yaml, or --measurements with --grid (see --help)"
            raise ValueError(msg)
        if args.out is None:
            msg = "--out: required with --measurements"
            raise ValueError(msg)
        from seethrough.scenario import ScenarioError

        try:
            sc = load_scenario(real_data_scenario(args))
        except ScenarioError as exc:
            # The scenario was made from the flags: name the flag, not the scenario field.
            flag = _FLAG_OF_FIELD.get(exc.field)
            if flag is None:
                raise
            text = str(exc)
            msg = f"{flag}: {text.split(': ', 1)[1] if ': ' in text else text}"
            raise ValueError(msg) from None
        out = Path(args.out)
    res = run_scenario(sc, out, force=args.force, progress=not args.quiet)
    if not args.quiet:
        print_metrics(res, file=sys.stdout)
    return 0


def print_metrics(res: Any, *, file: Any = None) -> None:
    """A short table of each reconstruction (and its errors when the truth is known)."""
    file = sys.stdout if file is None else file
    from seethrough.pipeline import metrics_table

    print(metrics_table(res), file=file)
