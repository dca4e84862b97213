"""``seethrough simulate``: write simulated RSSI measurements of a map to a CSV file."""

from __future__ import annotations

import argparse
import os
import sys

from seethrough.cli._types import positive, seed
from seethrough.defaults import PATH_LOSS_ETA, PATH_LOSS_K

DEFAULT_RATE = 15.0
"""Sampling rate (percent) when neither --rate nor --count is given (Fig. 5, 7)."""

EPILOG = """examples:
  seethrough simulate --out meas.csv
  seethrough simulate --map fig13 --shape 64 64 --strategy coordinated --rate 10 --out coord.csv
  seethrough simulate --map walls.png --resolution 0.1 --origin -3 -3 --count 500 \\
      --sigma0 2 --seed 7 --out meas.csv --baseline empty.csv
  seethrough simulate --map ring --alpha 5 --K -40 --eta 2.2 --sigma0 10.25 --out noisy.csv --force

The map is a built-in name (fig13, room, two_blocks, cross, ring; drawn at --shape)
or a .npy/.png/.pgm file (its own shape). Obstacle cells get decay --alpha, free cells 0.
RSSI follows Eq. 1 of the paper: y = K - 10 eta log10(d) - phi^T alpha + omega,
omega ~ N(0, sigma0^2). Random pairs use the square route of 256 positions one
--margin outside the grid, never both ends on one side; coordinated pairs sweep
parallel rays at angles 0, 90, 45, 135, ... degrees.
--baseline also writes the same links measured in the empty scene (alpha = 0,
independent noise), for centring with `center_with_baseline` (radio tomography).
"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate",
        help="simulate RSSI measurements of a map (measurement CSV)",
        description=(
            "Simulate wireless RSSI measurements of an obstacle map with the channel "
            "model of Eq. 1 and write them as a measurement CSV "
            "(tx_x, tx_y, rx_x, rx_y, rssi)."
        ),
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--map", default="fig13", metavar="NAME|FILE",
                   help="built-in map name or map file (default: fig13)")
    p.add_argument("--shape", type=int, nargs=2, default=None, metavar=("NY", "NX"),
                   help="shape of a built-in map (default: 64 64)")
    p.add_argument("--resolution", type=float, default=1.0,
                   help="cell side, metres (default: 1.0)")
    p.add_argument("--origin", type=float, nargs=2, default=(0.0, 0.0), metavar=("X", "Y"),
                   help="world position of the grid's lower-left corner (default: 0 0)")
    p.add_argument("--strategy", choices=("random", "coordinated"), default="random",
                   help="TX/RX sampling strategy (default: random)")
    how = p.add_mutually_exclusive_group()
    how.add_argument("--rate", type=float, default=None,
                     help=f"sampling rate, percent of the cells (default: {DEFAULT_RATE:g})")
    how.add_argument("--count", type=int, default=None, help="number of measurements")
    p.add_argument("--margin", type=float, default=None,
                   help="distance of the robots outside the grid, metres (default: one cell)")
    p.add_argument("--sigma0", type=float, default=0.0,
                   help="multipath noise standard deviation, dB (default: 0)")
    p.add_argument("--alpha", type=float, default=1.0,
                   help="decay coefficient of obstacle cells, dB per metre (default: 1.0)")
    p.add_argument("--K", type=float, default=PATH_LOSS_K, dest="K",
                   help=f"path-loss constant, dBm at 1 m (default: {PATH_LOSS_K:g})")
    p.add_argument("--eta", type=positive, default=PATH_LOSS_ETA,
                   help=f"path-loss exponent (default: {PATH_LOSS_ETA:g})")
    p.add_argument("--seed", type=seed, default=0, help="random seed (default: 0)")
    p.add_argument("--out", required=True, metavar="OUT.csv", help="measurement file to write")
    p.add_argument("--baseline", default=None, metavar="OUT.csv",
                   help="also write the empty-scene measurements of the same links")
    p.add_argument("--force", action="store_true", help="replace existing output files")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from seethrough._validation import check_scalar, fail
    from seethrough.channel import simulate_rssi
    from seethrough.grid import Grid
    from seethrough.maps import BUILTIN_MAPS, map_from_spec
    from seethrough.measurements import measurement_frame, write_measurements
    from seethrough.sampling import coordinated_pairs, n_measurements, random_pairs, square_route

    targets = [args.out] + ([args.baseline] if args.baseline else [])
    if args.baseline and os.path.abspath(args.baseline) == os.path.abspath(args.out):
        fail("--baseline", "a file different from --out", args.baseline)
    # Refuse before simulating, so that no file is half replaced.
    from seethrough.outputs import check_target

    for target, option in zip(targets, ("--out", "--baseline"), strict=False):
        check_target(target, force=args.force, name=option)
    if args.map not in BUILTIN_MAPS and args.shape is not None and not os.path.exists(args.map):
        # (without --shape, reading the map names the missing file)
        fail("--map", f"a built-in map ({', '.join(sorted(BUILTIN_MAPS))}) or a map file",
             args.map)
    if args.map not in BUILTIN_MAPS and args.shape is not None:
        fail("--shape", "no --shape with a map file (the file gives the shape)", args.shape)
    truth = map_from_spec(args.map, tuple(args.shape) if args.shape else (64, 64))
    grid = Grid(truth.shape, resolution=args.resolution, origin=tuple(args.origin))
    alpha_value = check_scalar("--alpha", args.alpha, low=0.0)
    if args.count is not None:
        m = int(check_scalar("--count", args.count, low=1, integer=True))
    else:
        m = n_measurements(grid, DEFAULT_RATE if args.rate is None else args.rate)
        if m < 1:
            rate = DEFAULT_RATE if args.rate is None else args.rate
            fail("--rate", f"a rate giving at least one measurement on {grid.n} cells"
                 + (" (the default rate; give --count or a larger --rate)"
                    if args.rate is None else ""), rate)
    rng = np.random.default_rng(args.seed)
    if args.strategy == "random":
        tx, rx = random_pairs(square_route(grid, margin=args.margin), m, seed=rng)
    else:
        tx, rx = coordinated_pairs(grid, m, margin=args.margin)
    alpha = alpha_value * truth.astype(float)
    print(
        f"simulate: map {args.map} {grid.ny}x{grid.nx} at {grid.resolution:g} m, "
        f"{args.strategy} {m} measurements ({100.0 * m / grid.n:.1f}% of the cells), "
        f"sigma0 {args.sigma0:g} dB",
        file=sys.stderr,
    )
    kw = {"K": args.K, "eta": args.eta, "sigma0": args.sigma0, "seed": rng}
    rssi = simulate_rssi(grid, alpha, tx, rx, **kw)
    frames = [measurement_frame(tx, rx, rssi)]
    if args.baseline:
        # Same links, empty scene; the generator has moved on, so the noise is independent.
        frames.append(measurement_frame(tx, rx, simulate_rssi(grid, 0.0 * alpha, tx, rx, **kw)))
    for target, df in zip(targets, frames, strict=True):
        write_measurements(target, df, force=args.force)
        print(f"simulate: wrote {len(df)} measurements to {target}", file=sys.stderr)
    return 0
