"""``seethrough laser``: simulate laser scans along a route and write the occupancy map.

The robot drives a loop around the grid (and, on the built-in ``fig13`` map, in
through the entrance at the lower right), scans with a simulated Hokuyo URG at
every pose, and maps with known poses (Eqs. 3-4); the cells are then split into
free / occupied / unknown with ψ_th (Sec. IV).
"""

from __future__ import annotations

import argparse
import sys

from seethrough.cli._types import seed
from seethrough.defaults import LASER_KEEP_DEG, LASER_RANGE_MAX, PSI_TH

FIG13_ENTRANCE = ((11.5 / 16, 1.5 / 16), (11.5 / 16, 5 / 16), (4 / 16, 5 / 16),
                  (12 / 16, 5 / 16), (12 / 16, 12.5 / 16))
"""Route into the ``fig13`` structure after the loop, in fractions (u, v) of the grid's
width and height: below the entrance gap, through it into the hall, along the hall and up
its right arm.  The loop starts and ends at the lower-right corner, next to the gap."""

EPILOG = f"""examples:
  seethrough laser --out laser-out
  seethrough laser --map fig13 --resolution 0.1 --keep-deg {LASER_KEEP_DEG:g} --out out --force
  seethrough laser --map room --shape 48 48 --resolution 0.125 --step 0.5 --seed 3 --out room-out
  seethrough laser --map walls.pgm --resolution 0.05 --origin -2 -2 --no-perimeter \\
      --via -2.5 -2.5 --via 1 -2.5 --via 1 0.5 --out walls-out
  seethrough laser --map office.yaml --out office-out   # a ROS map as the true map

The map is a built-in name (fig13, room, two_blocks, cross, ring; drawn at --shape),
a .npy/.png/.pgm map file (dark = obstacle), or a ROS map_server YAML (occupancy >= 50
is an obstacle, unknown is free; the YAML gives resolution and origin).
Route: a counter-clockwise loop --margin metres outside the grid, starting and ending at
--start-corner, followed by the --via waypoints (world metres); on fig13 the default
--via drives in through the entrance (--no-entrance to stay outside). Poses are taken
every --step metres or less, heading along the path.
Scanner: Hokuyo URG (range {LASER_RANGE_MAX:g} m, 240 degrees, 683 beams, 1 cm noise);
--keep-deg 60 keeps only the beams within +-60 degrees, as in Sec. VIII of the paper.
Output folder: map.yaml + map.pgm (ROS map_server, trinary: free / occupied / unknown
cells of the partition with --psi-th), psi.npy (log-odds map), poses.csv and laser.png.
"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "laser",
        help="simulate laser scans along a route and write the occupancy map (ROS map)",
        description=(
            "Simulate 2-D laser scans of an obstacle map along a route, build the "
            "occupancy grid with known poses (log-odds, Eqs. 3-4 of the paper), split it "
            "into free / occupied / unknown cells (Sec. IV) and write it as a ROS map."
        ),
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--map", default="fig13", metavar="NAME|FILE",
                   help="built-in map name, map file or ROS map YAML (default: fig13)")
    p.add_argument("--shape", type=int, nargs=2, default=None, metavar=("NY", "NX"),
                   help="shape of a built-in map (default: 64 64)")
    p.add_argument("--resolution", type=float, default=None,
                   help="cell side, metres (default: 0.1; a ROS map gives its own)")
    p.add_argument("--origin", type=float, nargs=2, default=None, metavar=("X", "Y"),
                   help="world position of the grid's lower-left corner (default: 0 0)")
    p.add_argument("--margin", type=float, default=None,
                   help="distance of the loop outside the grid, metres (default: 2 cells)")
    p.add_argument("--start-corner", default="lower-right",
                   choices=("lower-left", "lower-right", "upper-right", "upper-left"),
                   help="corner where the loop starts and ends (default: lower-right)")
    p.add_argument("--no-perimeter", action="store_true",
                   help="no loop around the grid: the route is the --via waypoints alone")
    p.add_argument("--via", type=float, nargs=2, action="append", default=None,
                   metavar=("X", "Y"), help="waypoint after the loop, metres (repeatable)")
    p.add_argument("--no-entrance", action="store_true",
                   help="on fig13, do not drive in through the entrance")
    p.add_argument("--step", type=float, default=0.25,
                   help="largest distance between poses, metres (default: 0.25)")
    p.add_argument("--keep-deg", type=float, default=None,
                   help="keep only beams within +-KEEP_DEG degrees (default: all 240 degrees)")
    p.add_argument("--range-max", type=float, default=LASER_RANGE_MAX,
                   help=f"scanner range, metres (default: {LASER_RANGE_MAX:g})")
    p.add_argument("--noise", type=float, default=None,
                   help="range noise standard deviation, metres (default: 0.01)")
    p.add_argument("--psi-th", type=float, default=PSI_TH,
                   help=f"log-odds threshold of the partition (default: {PSI_TH:g})")
    p.add_argument("--seed", type=seed, default=0, help="random seed (default: 0)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--force", action="store_true", help="replace an existing output folder")
    p.set_defaults(func=run)


def _truth_and_grid(args: argparse.Namespace):
    import numpy as np

    from seethrough._validation import fail
    from seethrough.grid import Grid

    if str(args.map).lower().endswith((".yaml", ".yml")):
        from seethrough.rosmap import read_ros_map

        for flag, value in (("--shape", args.shape), ("--resolution", args.resolution),
                            ("--origin", args.origin)):
            if value is not None:
                fail(flag, "nothing with a ROS map (its YAML gives the grid)", value)
        occ, grid = read_ros_map(args.map)
        return (occ >= 50).astype(np.uint8), grid
    from seethrough.maps import BUILTIN_MAPS, map_from_spec

    if args.map not in BUILTIN_MAPS and args.shape is not None:
        fail("--shape", "no --shape with a map file (the file gives the shape)", args.shape)
    truth = map_from_spec(args.map, tuple(args.shape) if args.shape else (64, 64))
    res = 0.1 if args.resolution is None else args.resolution
    origin = (0.0, 0.0) if args.origin is None else tuple(args.origin)
    return np.asarray(truth, dtype=np.uint8), Grid(truth.shape, resolution=res, origin=origin)


def _route(args: argparse.Namespace, grid):
    import numpy as np

    from seethrough._validation import fail
    from seethrough.laser import perimeter_waypoints

    parts = []
    if not args.no_perimeter:
        parts.append(perimeter_waypoints(grid, margin=args.margin, start=args.start_corner))
    if args.via:
        parts.append(np.asarray(args.via, dtype=float))
    elif args.map == "fig13" and not args.no_entrance and not args.no_perimeter:
        if args.start_corner != "lower-right":
            fail("--start-corner", "lower-right on fig13 (next to the entrance), or "
                 "--no-entrance", args.start_corner)
        xmin, _, ymin, _ = grid.extent
        frac = np.asarray(FIG13_ENTRANCE)
        inside = np.column_stack([xmin + frac[:, 0] * grid.width, ymin + frac[:, 1] * grid.height])
        below = [inside[0, 0], parts[0][0, 1]]  # on the loop's bottom edge, under the gap
        parts.append(np.vstack([below, inside[1:]]))
    if not parts:
        fail("--via", "waypoints when --no-perimeter is given", None)
    waypoints = np.vstack(parts)
    if waypoints.shape[0] < 2:
        fail("--via", "at least two waypoints when --no-perimeter is given", args.via)
    return waypoints


def _figure(path, truth, grid, free, occupied, poses, title: str) -> None:
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    laser = np.full(grid.shape, 0.5)
    laser[free] = 0.0
    laser[occupied] = 1.0
    fig = Figure(figsize=(9.0, 4.6))
    FigureCanvasAgg(fig)
    xmin, xmax, ymin, ymax = grid.extent
    pad = grid.resolution
    lim_x = (min(xmin, poses[:, 0].min()) - pad, max(xmax, poses[:, 0].max()) + pad)
    lim_y = (min(ymin, poses[:, 1].min()) - pad, max(ymax, poses[:, 1].max()) + pad)
    for ax, image, name in zip(
        fig.subplots(1, 2), (truth.astype(float), laser),
        ("true map", "laser map (white free, black occupied, gray unknown)"), strict=True
    ):
        ax.imshow(image, origin="lower", extent=grid.extent, cmap="gray_r", vmin=0, vmax=1,
                  interpolation="nearest")
        ax.plot(poses[:, 0], poses[:, 1], "-", color="tab:red", lw=1.0)
        ax.plot(poses[:, 0], poses[:, 1], ".", color="tab:red", ms=2.5)
        ax.set_xlim(*lim_x)
        ax.set_ylim(*lim_y)
        ax.set_aspect("equal")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def run(args: argparse.Namespace) -> int:

    import numpy as np

    from seethrough._validation import check_scalar
    from seethrough.laser import (
        Scanner,
        occupancy_grid,
        partition,
        poses_along,
        simulate_scans,
    )
    from seethrough.outputs import atomic_dir, check_target
    from seethrough.rosmap import log_odds_to_occupancy, write_ros_map

    check_target(args.out, force=args.force, kind="folder", name="--out")
    check_scalar("--step", args.step, low=0.0, low_inclusive=False)
    psi_th = check_scalar("--psi-th", args.psi_th, low=0.0, low_inclusive=False)
    truth, grid = _truth_and_grid(args)
    waypoints = _route(args, grid)
    poses = poses_along(waypoints, step=args.step)
    kw = {"range_max": args.range_max, "keep_deg": args.keep_deg}
    if args.noise is not None:
        kw["noise_std"] = args.noise
    scanner = Scanner(**kw)
    print(
        f"laser: map {args.map} {grid.ny}x{grid.nx} at {grid.resolution:g} m, "
        f"{len(poses)} scans of {scanner.beam_angles().size} beams",
        file=sys.stderr,
    )
    scans = simulate_scans(truth, grid, poses, scanner=scanner, seed=args.seed)
    psi = occupancy_grid(grid, scans, poses)
    free, occupied, unknown = partition(psi, psi_th)
    t = truth.astype(bool)
    wrong = int(np.sum(free & t) + np.sum(occupied & ~t))
    summary = (
        f"free {int(free.sum())}, occupied {int(occupied.sum())}, unknown {int(unknown.sum())} "
        f"of {grid.n} cells; {wrong} labelled cells disagree with the true map"
    )
    with atomic_dir(args.out, force=args.force) as tmp:
        write_ros_map(tmp / "map.yaml", log_odds_to_occupancy(psi, psi_th=psi_th), grid)
        np.save(tmp / "psi.npy", psi)
        np.savetxt(tmp / "poses.csv", poses, delimiter=",", header="x,y,theta", comments="",
                   fmt="%.6f")
        _figure(tmp / "laser.png", truth, grid, free, occupied, poses,
                f"{args.map}: {len(poses)} scans, psi_th = {psi_th:g}\n{summary}")
    print(f"laser: {summary}", file=sys.stderr)
    print(f"laser: wrote map.yaml, map.pgm, psi.npy, poses.csv, laser.png to {args.out}",
          file=sys.stderr)
    return 0
