"""``seethrough plan``: the next TX/RX positions from the measurements so far (Sec. VII)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from seethrough.cli._types import positive, seed

EPILOG = """examples:
  # 5 next pairs by the variance rule (Eq. 21) on a 64x64 grid of 1 m cells:
  seethrough plan --grid 64,64,1 --measurements meas.csv --K -30 --eta 2 --sigma0 0 --k 5
  # ad-hoc rule (Eq. 20), laser-free cells from a mask, JSON output:
  seethrough plan --grid 48,48,0.1 --origin 0 0 --zero free.npy --measurements meas.csv \\
      --baseline empty.csv --rule adhoc --k 3 --json next.json
  # everything (grid, route, laser partition, measurements, calibration) from a scenario:
  seethrough plan --scenario fig13.yaml --k 10 --d-max 2.0 --max-rotation 90

Positions: the square route of --n-positions (default 256) points one --margin outside
the grid (seethrough.sampling.square_route); robot 1 transmits, robot 2 receives.
The robots start at the last measurement's TX and RX (or --position X1 Y1 X2 Y2), their
antennas facing each other.  Pairs already measured are not proposed (--allow-repeats).
The k pairs are chosen greedily: each is added to the model with its predicted
measurement (variance rule: the BCS posterior; ad-hoc: the column sums of the rays)
before the next is chosen.  The centred measurement is ~y = path loss - RSSI (--K,
--eta) or the empty-scene baseline - RSSI (--baseline).
"""


def _parse_grid(text: str) -> tuple[int, int, float]:
    parts = text.split(",")
    try:
        if len(parts) != 3:
            raise ValueError
        ny, nx, res = int(parts[0]), int(parts[1]), float(parts[2])
    except ValueError:
        msg = f"--grid: expected NY,NX,RES (e.g. 64,64,1.0), got {text!r}"
        raise argparse.ArgumentTypeError(msg) from None
    return ny, nx, res


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plan",
        help="choose the next TX/RX positions from the current map (adaptive, Sec. VII)",
        description=(
            "Propose the next k pairs of TX/RX positions on the square route around the "
            "map, by the variance-based rule (Eq. 21: the ray through the cells of largest "
            "BCS posterior variance) or the ad-hoc rule (Eq. 20: the ray through the cells "
            "crossed least so far), among the admissible pairs of Eq. 19."
        ),
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    src = p.add_argument_group("scenario")
    src.add_argument("--scenario", default=None, metavar="FILE.yaml",
                     help="scenario file (grid, route, laser partition, measurements)")
    src.add_argument("--grid", type=_parse_grid, default=None, metavar="NY,NX,RES",
                     help="grid shape and cell size in metres (without --scenario)")
    src.add_argument("--origin", type=float, nargs=2, default=(0.0, 0.0), metavar=("X", "Y"),
                     help="lower-left corner of the grid, metres (default: 0 0)")
    src.add_argument("--zero", default=None, metavar="FREE.npy",
                     help="boolean (ny, nx) mask of laser-free cells I_f (fixed to 0)")
    src.add_argument("--margin", type=float, default=None,
                     help="distance of the route outside the grid, metres (default: one cell)")
    src.add_argument("--n-positions", type=int, default=None,
                     help="admissible positions on the route (default: 256)")
    meas = p.add_argument_group("measurements")
    meas.add_argument("--measurements", default=None, metavar="MEAS.csv",
                      help="measurement CSV so far (tx_x, tx_y, rx_x, rx_y, rssi)")
    meas.add_argument("--baseline", default=None, metavar="EMPTY.csv",
                      help="empty-scene measurements of the same links (centring)")
    meas.add_argument("--K", type=float, default=None, dest="K",
                      help="path-loss constant, dBm at 1 m (centring)")
    meas.add_argument("--eta", type=positive, default=None, help="path-loss exponent")
    rule = p.add_argument_group("rule")
    rule.add_argument("--rule", choices=("variance", "adhoc", "random"), default="variance",
                      help="selection rule (default: variance)")
    rule.add_argument("--k", type=int, default=1, metavar="N",
                      help="number of pairs to propose (default: 1)")
    rule.add_argument("--zeta", type=float, default=None,
                      help="correlation length of the BCS prior, metres (default: 0.2)")
    rule.add_argument("--sigma0", type=float, default=None,
                      help="initial noise std of EM, dB (default: 10.34, Sec. VIII; "
                           "0 for noiseless simulations)")
    rule.add_argument("--sigma-cell", type=float, default=None,
                      help="initial prior std of EM (default: 1)")
    rule.add_argument("--em-max-iter", type=int, default=None,
                      help="EM iteration cap (default: the scenario's, else 500)")
    rule.add_argument("--d-max", type=float, default=math.inf,
                      help="maximum step of each robot, metres (default: unlimited)")
    rule.add_argument("--max-rotation", type=float, default=None, metavar="DEG",
                      help="maximum antenna rotation of each robot, degrees (default: none)")
    rule.add_argument("--position", type=float, nargs=4, default=None,
                      metavar=("X1", "Y1", "X2", "Y2"),
                      help="current positions of robots 1 and 2 (default: last measurement)")
    rule.add_argument("--allow-repeats", action="store_true",
                      help="allow pairs already measured")
    rule.add_argument("--seed", type=seed, default=0, help="seed of the random rule")
    out = p.add_argument_group("output")
    out.add_argument("--json", default=None, metavar="OUT.json", help="write the pairs as JSON")
    out.add_argument("--force", action="store_true", help="replace an existing --json file")
    p.set_defaults(func=run)


def _centre(frame: Any, args: argparse.Namespace, cal: dict[str, Any] | None) -> Any:
    """ỹ of a measurement frame: baseline, or path loss from the flags or the scenario."""
    from seethrough import channel
    from seethrough._validation import fail
    from seethrough.measurements import read_measurements, to_arrays

    tx, rx, rssi = to_arrays(frame)
    if args.baseline:
        return channel.center_with_baseline(frame, read_measurements(args.baseline))
    if args.K is not None or args.eta is not None:
        if args.K is None or args.eta is None:
            fail("--K, --eta", "both path-loss parameters", {"K": args.K, "eta": args.eta})
        return channel.center_rssi(rssi, tx, rx, K=args.K, eta=args.eta)
    if cal is not None:
        if cal.get("baseline") is not None:
            return channel.center_with_baseline(frame, read_measurements(cal["baseline"]))
        if cal.get("K") is not None:
            return channel.center_rssi(rssi, tx, rx, K=cal["K"], eta=cal["eta"])
    fail("--K, --eta / --baseline", "a calibration to centre the RSSI (Eq. 2)", None)
    raise AssertionError  # pragma: no cover


def _from_scenario(args: argparse.Namespace) -> dict[str, Any]:
    """Grid, route, free mask and measurements of a scenario (seethrough.pipeline)."""
    import numpy as np

    from seethrough import pipeline, sampling
    from seethrough.defaults import N_POSITIONS
    from seethrough.scenario import load_scenario

    sc = load_scenario(args.scenario)
    grid = sc.grid
    truth = sc.truth_map
    alpha = None if truth is None else truth.astype(float) * float(sc.truth["alpha"])
    psi, _, _ = pipeline._laser_stage(sc, grid, truth)
    part = None if psi is None else pipeline.make_partition(psi, sc.laser["psi_th"])
    w = sc.wireless
    kw = {"n_positions": args.n_positions or w["n_positions"] or N_POSITIONS}
    route = sampling.square_route(grid, margin=args.margin if args.margin is not None
                                  else w["margin"], **kw)
    bcs_cfg = sc.method["bcs"]
    out: dict[str, Any] = {"grid": grid, "route": route,
                           "zero": None if part is None else part.free,
                           "zeta": None if bcs_cfg["zeta"] == "auto" else bcs_cfg["zeta"],
                           "sigma0": None if bcs_cfg["sigma0"] == "auto" else bcs_cfg["sigma0"],
                           "sigma_cell": bcs_cfg["sigma_cell"],
                           "em": {"max_iter": bcs_cfg["max_iter"], "tol": bcs_cfg["tol"],
                                  "update": bcs_cfg["update"]}}
    if args.measurements is None:
        seeds = np.random.SeedSequence(w["seed"]).spawn(3)
        wl = pipeline._wireless_stage(sc, grid, alpha, part, seeds)
        out.update(tx=wl["tx"], rx=wl["rx"], y=wl["y"])
    else:
        out["calibration"] = sc.calibration
    return out


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from seethrough import sampling
    from seethrough._validation import check_mask, check_scalar, fail
    from seethrough.defaults import SIGMA0_INIT_REAL, SIGMA_CELL_INIT, TAU_MAX_NOISY, ZETA
    from seethrough.grid import Grid
    from seethrough.measurements import read_measurements, to_arrays
    from seethrough.outputs import atomic_file, check_target
    from seethrough.planning import plan_next

    if args.json:
        check_target(args.json, force=args.force, name="--json")
    k = int(check_scalar("--k", args.k, low=1, integer=True))
    if (args.scenario is None) == (args.grid is None):
        fail("--scenario, --grid", "exactly one of --scenario and --grid",
             {"scenario": args.scenario, "grid": args.grid})
    cfg: dict[str, Any] = {}
    if args.scenario is not None:
        cfg = _from_scenario(args)
        grid, route = cfg["grid"], cfg["route"]
    else:
        ny, nx, res = args.grid
        grid = Grid((ny, nx), resolution=res, origin=tuple(args.origin))
        kw = {} if args.n_positions is None else {"n_positions": args.n_positions}
        route = sampling.square_route(grid, margin=args.margin, **kw)
    zero = cfg.get("zero")
    if args.zero is not None:
        try:
            arr = np.load(args.zero, allow_pickle=False)
        except (ValueError, OSError) as exc:
            msg = f"--zero: cannot read {args.zero} as a .npy mask ({exc})"
            raise ValueError(msg) from None
        zero = check_mask("--zero", arr, grid.shape)
    if "tx" in cfg:
        tx, rx, y = cfg["tx"], cfg["rx"], cfg["y"]
    elif args.measurements is not None:
        frame = read_measurements(args.measurements)
        tx, rx, _ = to_arrays(frame)
        if args.rule == "variance" or args.baseline or args.K is not None:
            y = _centre(frame, args, cfg.get("calibration"))
        else:
            y = np.zeros(len(frame))  # Eq. 20 and the random rule only need the rays
    else:
        tx = rx = np.zeros((0, 2))
        y = np.zeros(0)
    zeta = args.zeta if args.zeta is not None else (cfg.get("zeta") or ZETA)
    sigma0 = args.sigma0 if args.sigma0 is not None else cfg.get("sigma0")
    if sigma0 is None:
        sigma0 = SIGMA0_INIT_REAL
    sigma_cell = args.sigma_cell if args.sigma_cell is not None else cfg.get(
        "sigma_cell", SIGMA_CELL_INIT)
    rot = math.inf if args.max_rotation is None else math.radians(
        check_scalar("--max-rotation", args.max_rotation, low=0.0))
    current = None if args.position is None else np.reshape(args.position, (2, 2))
    if current is not None and len(route) > 1:
        pos = np.asarray(route.positions, dtype=float)
        gaps = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=2)
        np.fill_diagonal(gaps, np.inf)
        spacing = float(np.median(gaps.min(axis=1)))
        off = np.linalg.norm(current[:, None, :] - pos[None, :, :], axis=2).min(axis=1)
        if (off > 2.0 * spacing).any():
            fail("--position", f"the robots' positions on the route (within {2 * spacing:.3g} m "
                 "of its positions)", args.position)
    em = dict(cfg.get("em", {"max_iter": TAU_MAX_NOISY}))
    if args.em_max_iter is not None:
        em["max_iter"] = int(check_scalar("--em-max-iter", args.em_max_iter, low=1,
                                          integer=True))
    table = plan_next(
        grid, route, tx=tx, rx=rx, y=y, k=k, rule=args.rule, zero=zero, zeta=zeta,
        sigma0=sigma0, sigma_cell=sigma_cell, current=current,
        d_max=check_scalar("--d-max", args.d_max, low=0.0, allow_inf=True),
        max_rotation=rot, exclude_measured=not args.allow_repeats,
        bcs_options=em, seed=args.seed,
    )
    # The ad-hoc and random rules predict nothing: no columns of NaN.
    table = table.drop(columns=[c for c in ("predicted_mean", "predicted_std")
                                if c in table and table[c].isna().all()])
    print(f"plan: {len(y)} measurements so far, {args.rule} rule, next {k} pair(s) "
          f"on a route of {len(route)} positions", file=sys.stderr)
    with np.printoptions(precision=4):
        print(table.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    if args.json:
        doc = {"rule": args.rule, "n_measurements": int(len(y)),
               "grid": {"shape": list(grid.shape), "resolution": grid.resolution,
                        "origin": list(grid.origin)},
               "pairs": json.loads(table.to_json(orient="records"))}
        with atomic_file(args.json, force=args.force) as tmp:
            with open(tmp, "w", encoding="utf-8") as fh:
                json.dump(doc, fh, indent=2)
        print(f"plan: wrote {args.json}", file=sys.stderr)
    return 0
