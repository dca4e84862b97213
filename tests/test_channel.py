"""The channel model of Eq. 1-2: simulation, path-loss and noise fits, centring."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from seethrough import channel
from seethrough.grid import Grid
from seethrough.rays import ray_matrix

LOG10_E = np.log10(np.e)


def _los_links(rng: np.random.Generator, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Random links with lengths spread over [1, 50] m (a log-spread regressor)."""
    tx = rng.uniform(-100, 100, size=(m, 2))
    d = 10 ** rng.uniform(0, np.log10(50), size=m)
    phi = rng.uniform(0, 2 * np.pi, size=m)
    return tx, tx + d[:, None] * np.column_stack([np.cos(phi), np.sin(phi)])


def test_path_loss_analytic() -> None:
    # K at 1 m, and 10 eta dB less per decade of distance.
    got = channel.path_loss([1.0, 10.0, 100.0], K=-40.0, eta=2.5)
    np.testing.assert_allclose(got, [-40.0, -65.0, -90.0], rtol=0, atol=1e-12)


def test_path_loss_rejects_zero_distance() -> None:
    with pytest.raises(ValueError, match="distance.*> 0.*0.0"):
        channel.path_loss([1.0, 0.0], K=-40.0, eta=2.0)
    with pytest.raises(ValueError, match="tx, rx: expected distinct"):
        channel.center_rssi([-50.0], [[1.0, 1.0]], [[1.0, 1.0]], K=-40.0, eta=2.0)


def test_simulate_hand_case_one_row_of_walls() -> None:
    # Grid 1 x 5 of unit cells; a horizontal ray at y = 0.5 from x = -1 to x = 6 crosses
    # all five cells over 1 m each.  Cells 1 and 3 have alpha 2 and 5: shadowing is
    # (2 + 5) * 1 m * log10(e) dB; the distance is 7 m.
    grid = Grid((1, 5))
    alpha = np.array([[0.0, 2.0, 0.0, 5.0, 0.0]])
    y = channel.simulate_rssi(grid, alpha, [[-1.0, 0.5]], [[6.0, 0.5]], K=-30.0, eta=2.0)
    expected = -30.0 - 20.0 * np.log10(7.0) - 7.0 * LOG10_E
    np.testing.assert_allclose(y, [expected], rtol=0, atol=1e-12)


def test_centred_measurements_equal_phi_alpha_plus_noise() -> None:
    rng = np.random.default_rng(11)
    grid = Grid((12, 10), resolution=0.5, origin=(-1.0, 2.0))
    alpha = rng.uniform(0, 3, size=grid.shape) * (rng.random(grid.shape) < 0.3)
    m = 200
    tx = rng.uniform(-3, 6, size=(m, 2)) + [0, 2]
    rx = rng.uniform(-3, 6, size=(m, 2)) + [0, 2]
    K, eta, sigma0, seed = -35.0, 2.3, 1.7, 1234
    rssi = channel.simulate_rssi(grid, alpha, tx, rx, K=K, eta=eta, sigma0=sigma0, seed=seed)
    # The documented noise draw: one call sigma0 * standard_normal(m) on the seed's generator.
    omega = sigma0 * np.random.default_rng(seed).standard_normal(m)
    y = channel.center_rssi(rssi, tx, rx, K=K, eta=eta)
    phi_alpha = ray_matrix(grid, tx, rx) @ alpha.ravel()
    # Eq. 1 adds omega to the RSSI; centring flips the sign, so the paper's omega of Eq. 2
    # is -omega here.  Rounding only: values are O(100) dB.
    np.testing.assert_allclose(y, phi_alpha - omega, rtol=0, atol=1e-10)
    # A Generator may be passed instead of a seed, with the same result.
    again = channel.simulate_rssi(
        grid, alpha, tx, rx, K=K, eta=eta, sigma0=sigma0, seed=np.random.default_rng(seed)
    )
    np.testing.assert_array_equal(again, rssi)


def test_fit_path_loss_noiseless_matches_polyfit() -> None:
    rng = np.random.default_rng(3)
    tx, rx = _los_links(rng, 50)
    d = np.linalg.norm(tx - rx, axis=1)
    rssi = rng.normal(-50, 5, size=50)  # arbitrary data: compare with the textbook LS fit
    K, eta = channel.fit_path_loss(tx, rx, rssi)
    slope, intercept = np.polyfit(-10 * np.log10(d), rssi, 1)
    np.testing.assert_allclose([K, eta], [intercept, slope], rtol=1e-9)
    # Exact data of Eq. 1 is recovered to rounding.
    exact = -28.0 - 10 * 2.7 * np.log10(d)
    np.testing.assert_allclose(channel.fit_path_loss(tx, rx, exact), (-28.0, 2.7), atol=1e-9)


def test_fit_path_loss_recovers_parameters_within_standard_error() -> None:
    rng = np.random.default_rng(5)
    m, K, eta, sigma0 = 400, -31.0, 2.2, 3.0
    tx, rx = _los_links(rng, m)
    rssi = channel.simulate_rssi(
        Grid((4, 4), origin=(500.0, 500.0)), np.zeros((4, 4)), tx, rx,
        K=K, eta=eta, sigma0=sigma0, seed=rng,
    )
    K_hat, eta_hat = channel.fit_path_loss(tx, rx, rssi)
    # OLS standard errors sigma0 * sqrt(diag((X^T X)^-1)) with X = [1, -10 log10 d];
    # 5 standard errors: a false failure has probability < 1e-6.
    X = np.column_stack([np.ones(m), -10 * np.log10(np.linalg.norm(tx - rx, axis=1))])
    se = sigma0 * np.sqrt(np.diag(np.linalg.inv(X.T @ X)))
    assert abs(K_hat - K) < 5 * se[0]
    assert abs(eta_hat - eta) < 5 * se[1]


def test_fit_path_loss_needs_two_lengths() -> None:
    with pytest.raises(ValueError, match="two links of different lengths"):
        channel.fit_path_loss([[0, 0], [5, 5]], [[1, 0], [5, 6]], [-40.0, -41.0])


def test_fit_noise_hand_case_and_recovery() -> None:
    # mean 2.5, unbiased variance ((1.5^2 + 0.5^2) * 2) / 3 = 5/3.
    mean, sigma = channel.fit_noise([1.0, 2.0, 3.0, 4.0])
    assert mean == pytest.approx(2.5, abs=1e-15)
    assert sigma == pytest.approx(np.sqrt(5 / 3), rel=1e-14)
    assert channel.fit_noise([1.0, 2.0, 3.0, 4.0], ddof=0)[1] == pytest.approx(np.sqrt(1.25))
    rng = np.random.default_rng(8)
    n, mu, s = 20_000, 0.22, 10.25  # the fit of Fig. 2
    mean, sigma = channel.fit_noise(rng.normal(mu, s, size=n))
    # Standard errors s / sqrt(n) for the mean and s / sqrt(2 n) for the std; 5 of them.
    assert abs(mean - mu) < 5 * s / np.sqrt(n)
    assert abs(sigma - s) < 5 * s / np.sqrt(2 * n)


def test_fit_noise_rejects_too_few() -> None:
    with pytest.raises(ValueError, match="residuals: expected more than 1 samples"):
        channel.fit_noise([1.0])


def _frame(rows: list[tuple], ids: bool) -> pd.DataFrame:
    cols = ["tx_x", "tx_y", "rx_x", "rx_y", "rssi"] + (["tx_id", "rx_id"] if ids else [])
    return pd.DataFrame(rows, columns=cols)


@pytest.mark.parametrize("ids", [False, True])
def test_center_with_baseline_hand_case(ids: bool) -> None:
    A, B, C, D = (0.0, 0.0), (4.0, 0.0), (0.0, 3.0), (4.0, 3.0)

    def row(p: tuple, q: tuple, rssi: float, pid: str, qid: str) -> tuple:
        return (*p, *q, rssi, pid, qid) if ids else (*p, *q, rssi)

    baseline = _frame(
        [
            row(A, B, -50.0, "a", "b"),
            row(B, A, -52.0, "b", "a"),  # repeated packet, other direction: mean -51
            row(D, C, -60.0, "d", "c"),  # measured D->C, used for C->D
            row(A, D, -70.0, "a", "d"),
        ],
        ids,
    )
    meas = _frame(
        [row(C, D, -72.5, "c", "d"), row(B, A, -55.0, "b", "a"), row(A, B, -51.0, "a", "b")],
        ids,
    )
    got = channel.center_with_baseline(meas, baseline)
    # baseline mean minus measurement: -60 - (-72.5), -51 - (-55), -51 - (-51).
    np.testing.assert_allclose(got, [12.5, 4.0, 0.0], rtol=0, atol=1e-12)


def test_center_with_baseline_position_tolerance_and_missing_link() -> None:
    baseline = _frame([(0.0, 0.0, 4.0, 0.0, -50.0)], ids=False)
    # Positions 0.2 mm off (within the 1 mm rounding) still match.
    near = _frame([(4.0002, -0.0001, 0.0001, 0.0, -53.0)], ids=False)
    np.testing.assert_allclose(channel.center_with_baseline(near, baseline), [3.0], atol=1e-12)
    far = _frame([(0.0, 0.0, 4.0, 0.0, -53.0), (0.0, 0.0, 4.0, 0.5, -53.0)], ids=False)
    with pytest.raises(ValueError, match=r"row 1 \(tx_x=0, tx_y=0, rx_x=4, rx_y=0.5\)"):
        channel.center_with_baseline(far, baseline)


def test_center_with_baseline_uses_ids_when_both_frames_have_them() -> None:
    # Same ids at different positions: ids decide, positions are ignored.
    baseline = _frame([(0.0, 0.0, 4.0, 0.0, -50.0, 1, 2)], ids=True)
    meas = _frame([(9.0, 9.0, 8.0, 8.0, -54.0, 2.0, 1.0)], ids=True)  # float ids 2.0 == 2
    np.testing.assert_allclose(channel.center_with_baseline(meas, baseline), [4.0], atol=1e-12)
    with pytest.raises(ValueError, match=r"row 0 \(tx_id=3, rx_id=1\)"):
        channel.center_with_baseline(_frame([(0, 0, 4, 0, -54.0, 3, 1)], ids=True), baseline)


def test_center_with_baseline_rejects_missing_columns() -> None:
    bad = pd.DataFrame({"tx_x": [0.0], "tx_y": [0.0], "rx_x": [1.0], "rx_y": [0.0]})
    good = _frame([(0.0, 0.0, 1.0, 0.0, -40.0)], ids=False)
    with pytest.raises(ValueError, match="baseline: expected columns .*missing rssi"):
        channel.center_with_baseline(good, bad)


def test_simulate_rejects_bad_alpha() -> None:
    grid = Grid((3, 4))
    with pytest.raises(ValueError, match=r"alpha: expected decay coefficients shaped \(3, 4\)"):
        channel.simulate_rssi(grid, np.zeros((4, 3)), [[-1, 0.5]], [[5, 0.5]])
    with pytest.raises(ValueError, match="alpha: expected decay coefficients >= 0"):
        channel.simulate_rssi(grid, -np.ones((3, 4)), [[-1, 0.5]], [[5, 0.5]])
