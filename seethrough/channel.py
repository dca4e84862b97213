"""The wireless channel model (Sec. II-B of the paper).

The RSSI of the link from a transmitter at ξᵢ to a receiver at ξⱼ is, in dB
(Eq. 1)::

    y = K − 10 η log10(‖ξᵢ − ξⱼ‖) − φᵀ(ξᵢ, ξⱼ) α + ω

with the path loss ``K − 10 η log10 d``, the shadowing ``φᵀα`` (one row of
the ray matrix Φ, :func:`seethrough.rays.ray_matrix`) and the multipath
noise ω ~ N(0, σ₀²).  Subtracting the RSSI from the path loss gives the
centred measurements of Eq. 2, ``ỹ = Φα + ω``, which the solvers take.

Two ways of centring are offered:

* :func:`center_rssi` subtracts a fitted path-loss model (K and η from a few
  line-of-sight links, :func:`fit_path_loss`), as in the paper;
* :func:`center_with_baseline` subtracts, link by link, the RSSI measured on
  the same TX/RX link in the empty scene (the radio-tomography practice,
  used with real data where one path-loss model fits poorly).

Distances are in metres, RSSI in dBm, α in dB per metre (per unit of the
``log10(e)``-scaled length of the ray matrix).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from seethrough._validation import check_array, check_points, check_rng, check_scalar, fail
from seethrough.defaults import PATH_LOSS_ETA, PATH_LOSS_K
from seethrough.grid import as_grid

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "BASELINE_TOLERANCE",
    "ball_radius",
    "center_rssi",
    "center_with_baseline",
    "distances",
    "fit_noise",
    "fit_path_loss",
    "path_loss",
    "simulate_rssi",
]

BASELINE_TOLERANCE = 1e-3
"""Positions closer than this (metres, after rounding to a multiple of it) are
the same robot position when links are matched by position (1 mm)."""


def _check_distance(distance: Any, name: str = "distance") -> np.ndarray:
    d = check_array(name, distance)
    if d.size and np.any(d <= 0):
        bad = int(np.flatnonzero(d.ravel() <= 0)[0])
        msg = (
            f"{name}: expected TX-RX distances > 0 (log10 of the distance in Eq. 1), "
            f"got {d.ravel()[bad]!r} at index {bad}"
        )
        raise ValueError(msg)
    return d


def distances(tx: Any, rx: Any) -> np.ndarray:
    """TX–RX distances ``‖tx − rx‖`` in metres, checked to be > 0.

    Parameters
    ----------
    tx, rx : array_like, shape (m, 2)
        Positions ``(x, y)`` in metres of the transmitters and receivers.

    Returns
    -------
    numpy.ndarray, shape (m,)

    Raises
    ------
    ValueError
        If the shapes differ or a TX and its RX are at the same position
        (the path loss of Eq. 1 is undefined at distance 0).
    """
    tx = check_points("tx", tx)
    rx = check_points("rx", rx, tx.shape[0])
    d = np.hypot(tx[:, 0] - rx[:, 0], tx[:, 1] - rx[:, 1])
    if np.any(d <= 0):
        bad = int(np.flatnonzero(d <= 0)[0])
        msg = (
            f"tx, rx: expected distinct TX and RX positions (distance > 0 in Eq. 1), "
            f"got both at {tuple(tx[bad])} in measurement {bad}"
        )
        raise ValueError(msg)
    return d


def path_loss(distance: Any, *, K: float = PATH_LOSS_K, eta: float = PATH_LOSS_ETA) -> np.ndarray:
    """Path-loss term ``K − 10 η log10(d)`` of Eq. 1, in dBm.

    Parameters
    ----------
    distance : array_like
        TX–RX distances in metres, all > 0.
    K : float
        Path-loss constant (dBm at 1 m); default :data:`seethrough.defaults.PATH_LOSS_K`.
    eta : float
        Path-loss exponent η; default :data:`seethrough.defaults.PATH_LOSS_ETA`.

    Returns
    -------
    numpy.ndarray
        Same shape as ``distance``.

    Examples
    --------
    >>> path_loss([1.0, 10.0], K=-30.0, eta=2.0)
    array([-30., -50.])
    """
    d = _check_distance(distance)
    K = check_scalar("K", K)
    # Any finite η: a fit to few noisy line-of-sight links can come out ≤ 0 (the
    # calibration experiment measures exactly that); user input is checked at the CLI.
    eta = check_scalar("eta", eta)
    return K - 10.0 * eta * np.log10(d)


def _check_alpha(alpha: Any, n: int, shape: tuple[int, int]) -> np.ndarray:
    a = check_array("alpha", alpha)
    if a.shape not in (tuple(shape), (n,)):
        fail("alpha", f"decay coefficients shaped {tuple(shape)} or ({n},)", a)
    a = a.ravel()
    if np.any(a < 0):
        fail("alpha", "decay coefficients >= 0 (Sec. II-B)", alpha)
    return a


def simulate_rssi(
    grid: Any,
    alpha: Any,
    tx: Any,
    rx: Any,
    *,
    K: float = PATH_LOSS_K,
    eta: float = PATH_LOSS_ETA,
    sigma0: float = 0.0,
    seed: Any = None,
) -> np.ndarray:
    """Simulate RSSI measurements with the channel model of Eq. 1.

    ``y = K − 10 η log10(d) − Φ α + ω`` with ``d = ‖tx − rx‖`` and
    ``Φ = ray_matrix(grid, tx, rx)``.

    Parameters
    ----------
    grid : Grid or (ny, nx)
        The workspace grid.
    alpha : array_like, shape (ny, nx) or (n,)
        Decay coefficient α of every cell, ≥ 0 (0 where free), dB per metre.
    tx, rx : array_like, shape (m, 2)
        Transmitter and receiver positions, metres.
    K, eta : float
        Path-loss constant and exponent.
    sigma0 : float, default 0.0
        Standard deviation σ₀ of the multipath noise ω, dB.
    seed : int, numpy.random.Generator or None
        Source of the noise.  The noise is drawn as exactly one call
        ``sigma0 * rng.standard_normal(m)`` (made even when ``sigma0 == 0``,
        so that the generator advances the same way whatever σ₀), which lets
        a caller reproduce ω from the same seed.

    Returns
    -------
    numpy.ndarray, shape (m,)
        RSSI in dBm.
    """
    from seethrough.rays import ray_matrix

    grid = as_grid(grid)
    a = _check_alpha(alpha, grid.n, grid.shape)
    d = distances(tx, rx)
    sigma0 = check_scalar("sigma0", sigma0, low=0.0)
    rng = check_rng(seed)
    phi = ray_matrix(grid, np.asarray(tx, dtype=float), np.asarray(rx, dtype=float))
    omega = sigma0 * rng.standard_normal(d.shape[0])
    return path_loss(d, K=K, eta=eta) - phi @ a + omega


def fit_path_loss(tx: Any, rx: Any, rssi: Any) -> tuple[float, float]:
    """Least-squares fit of K and η from line-of-sight links (Sec. II-B).

    Solves ``min_{K, η} Σᵢ (yᵢ − K + 10 η log10 dᵢ)²``, the ordinary
    least-squares regression of the RSSI on ``−10 log10 d``.

    Parameters
    ----------
    tx, rx : array_like, shape (m, 2)
        Positions of line-of-sight links (nothing between TX and RX).
    rssi : array_like, shape (m,)
        Their RSSI, dBm.

    Returns
    -------
    (K, eta) : tuple of float

    Raises
    ------
    ValueError
        With fewer than two links or fewer than two distinct distances
        (η is then not identifiable).
    """
    d = distances(tx, rx)
    y = check_array("rssi", rssi)
    if y.shape != d.shape:
        fail("rssi", f"a vector of length {d.shape[0]} (one per link)", y)
    u = -10.0 * np.log10(d)
    if d.shape[0] < 2 or np.ptp(u) <= 1e-12 * max(1.0, float(np.abs(u).max())):
        fail("tx, rx", "at least two links of different lengths to fit K and eta", d)
    design = np.column_stack([np.ones_like(u), u])
    (K, eta), *_ = np.linalg.lstsq(design, y, rcond=None)
    return float(K), float(eta)


def center_rssi(
    rssi: Any, tx: Any, rx: Any, *, K: float = PATH_LOSS_K, eta: float = PATH_LOSS_ETA
) -> np.ndarray:
    """Centred measurements ``ỹ = (K − 10 η log10 d) − y`` (Eq. 2).

    With RSSI from Eq. 1, ``ỹ = Φ α − ω`` term by term; since ω is zero-mean
    and symmetric, this is the paper's ``ỹ = Φα + ω`` (the sign of the noise
    sample flips).

    Parameters
    ----------
    rssi : array_like, shape (m,)
        RSSI, dBm.
    tx, rx : array_like, shape (m, 2)
        Positions, metres.
    K, eta : float
        Path-loss parameters (e.g. from :func:`fit_path_loss`).

    Returns
    -------
    numpy.ndarray, shape (m,)
    """
    d = distances(tx, rx)
    y = check_array("rssi", rssi)
    if y.shape != d.shape:
        fail("rssi", f"a vector of length {d.shape[0]} (one per link)", y)
    return path_loss(d, K=K, eta=eta) - y


def fit_noise(residuals: Any, *, ddof: int = 1) -> tuple[float, float]:
    """Gaussian fit of the noise samples ω = ỹ − Φα (Fig. 2).

    Parameters
    ----------
    residuals : array_like
        Noise samples, dB (any shape; flattened).
    ddof : int, default 1
        Delta degrees of freedom of the standard deviation:
        ``σ̂₀ = sqrt(Σ (ωᵢ − μ̂)² / (N − ddof))``.  The default 1 is the
        unbiased variance (MATLAB's ``normfit``); 0 is the maximum-likelihood
        fit.

    Returns
    -------
    (mean, sigma0) : tuple of float
        μ̂ and σ̂₀ of the best Gaussian fit.
    """
    r = check_array("residuals", residuals).ravel()
    ddof = int(check_scalar("ddof", ddof, low=0, integer=True))
    if r.shape[0] <= ddof:
        fail("residuals", f"more than {ddof} samples", r)
    return float(r.mean()), float(r.std(ddof=ddof))


# --- baseline centring ----------------------------------------------------------------

_POSITION_COLUMNS = ("tx_x", "tx_y", "rx_x", "rx_y")


def _normalise_ids(values: Any) -> np.ndarray:
    """Ids as strings, with whole-number floats written as integers (1.0 -> "1")."""
    import pandas as pd

    s = pd.Series(values)
    if s.dtype.kind == "f" and np.all(np.isfinite(s)) and np.all(s == np.round(s)):
        s = s.astype(np.int64)
    return s.astype(str).to_numpy()


def _link_keys(df: pd.DataFrame, name: str, use_ids: bool, tolerance: float) -> pd.DataFrame:
    """Undirected link key: the two endpoint keys ordered, so that a→b equals b→a."""
    import pandas as pd

    if use_ids:
        if df["tx_id"].isna().any() or df["rx_id"].isna().any():
            col = "tx_id" if df["tx_id"].isna().any() else "rx_id"
            row = int(np.flatnonzero(df[col].isna().to_numpy())[0])
            msg = f"{name}: expected a {col} on every row, got a missing value in row {row}"
            raise ValueError(msg)
        a = _normalise_ids(df["tx_id"].to_numpy())
        b = _normalise_ids(df["rx_id"].to_numpy())
        swap = a > b
        return pd.DataFrame({"k0": np.where(swap, b, a), "k1": np.where(swap, a, b)})
    pos = df.loc[:, list(_POSITION_COLUMNS)].to_numpy(dtype=float)
    q = np.round(pos / tolerance).astype(np.int64)
    a, b = q[:, :2], q[:, 2:]
    # Lexicographic order of the endpoints (x first, then y).
    swap = (a[:, 0] > b[:, 0]) | ((a[:, 0] == b[:, 0]) & (a[:, 1] > b[:, 1]))
    lo = np.where(swap[:, None], b, a)
    hi = np.where(swap[:, None], a, b)
    return pd.DataFrame({"k0": lo[:, 0], "k1": lo[:, 1], "k2": hi[:, 0], "k3": hi[:, 1]})


def center_with_baseline(
    measurements: pd.DataFrame,
    baseline: pd.DataFrame,
    *,
    tolerance: float = BASELINE_TOLERANCE,
) -> np.ndarray:
    """Centre RSSI with an empty-scene baseline, link by link (radio tomography).

    ``ỹᵢ = ȳ_baseline(link i) − yᵢ``: the shadowing of Eq. 1 is the drop of
    the RSSI on a link from its value with no obstacle, so path loss (and
    any per-link bias of antennas and hardware) cancels without a fitted K
    and η.  With baseline noise independent of the measurement noise,
    ``ỹ = Φα + ω`` with ``Var ω = σ₀² (1 + 1/r)`` for r baseline packets
    averaged on the link.

    Links are undirected: a TX→RX measurement matches a baseline taken in
    either direction (tx and rx swapped).  Repeated packets on the same link
    in the baseline are averaged.  Links are identified

    * by ``(tx_id, rx_id)`` when both frames have both columns (ids compared
      as text, with whole-number floats read as integers), otherwise
    * by the positions ``tx_x, tx_y, rx_x, rx_y`` rounded to multiples of
      ``tolerance`` (default 1 mm): positions within the same rounding bin
      are the same robot position.

    Parameters
    ----------
    measurements, baseline : pandas.DataFrame
        Measurement frames (columns ``tx_x, tx_y, rx_x, rx_y, rssi`` and
        optionally ``tx_id, rx_id``), e.g. from
        :func:`seethrough.measurements.read_measurements`.
    tolerance : float, default :data:`BASELINE_TOLERANCE`
        Rounding step of the positions in metres when matching by position.

    Returns
    -------
    numpy.ndarray, shape (len(measurements),)
        ỹ in the row order of ``measurements``.

    Raises
    ------
    ValueError
        If a measurement has no baseline link (the message names the row),
        or either frame lacks a column or holds non-finite values.
    """
    from seethrough.measurements import check_measurements

    meas = check_measurements("measurements", measurements)
    base = check_measurements("baseline", baseline)
    tolerance = check_scalar("tolerance", tolerance, low=0.0, low_inclusive=False)
    use_ids = all(c in f.columns for f in (meas, base) for c in ("tx_id", "rx_id"))
    kb = _link_keys(base, "baseline", use_ids, tolerance)
    kb["ref"] = base["rssi"].to_numpy(dtype=float)
    ref = kb.groupby(list(kb.columns[:-1]), sort=False)["ref"].mean()
    km = _link_keys(meas, "measurements", use_ids, tolerance)
    joined = km.merge(ref.reset_index(), how="left", on=list(km.columns), sort=False)
    y_ref = joined["ref"].to_numpy(dtype=float)
    missing = np.flatnonzero(np.isnan(y_ref))
    if missing.size:
        i = int(missing[0])
        cols = ("tx_id", "rx_id") if use_ids else _POSITION_COLUMNS
        if use_ids:
            values = [_normalise_ids(meas[c].to_numpy())[i] for c in cols]
        else:
            values = [f"{float(meas[c].iloc[i]):g}" for c in cols]
        link = ", ".join(f"{c}={v}" for c, v in zip(cols, values, strict=True))
        from seethrough.measurements import describe_rows

        where = describe_rows(measurements, i)
        msg = (
            f"measurements: expected a baseline measurement on every link, got none for "
            f"{where} ({link}); {missing.size} row(s) unmatched in all"
        )
        raise ValueError(msg)
    return y_ref - meas["rssi"].to_numpy(dtype=float)


def ball_radius(sigma0: float, m: int) -> float:
    """eps for ``constraint="ball"`` from the noise level: σ₀·√(m + 2√(2m)).

    With ω ~ N(0, σ₀² I_m), ‖ω‖²/σ₀² is χ²_m (mean m, standard deviation
    √(2m)); the radius is two standard deviations above the mean, so the true
    map is feasible with probability ≈ 0.98 (for large m).

    Examples
    --------
    >>> round(ball_radius(0.1, 100), 6)
    1.132626
    """
    s0 = check_scalar("sigma0", sigma0, low=0.0)
    mm = check_scalar("m", m, low=1, integer=True)
    return s0 * math.sqrt(mm + 2.0 * math.sqrt(2.0 * mm))
