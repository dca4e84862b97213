"""Channel calibration accuracy: how many line-of-sight links fit the path loss?

Sec. II-B of the paper estimates K and η "through a few line-of-sight (LOS)
transmissions" and σ₀ from the residuals (Fig. 2).  This experiment measures
the error of those fits (:func:`seethrough.channel.fit_path_loss`,
:func:`seethrough.channel.fit_noise`) against the number of LOS links and the
multipath noise level, so that a user can plan a calibration run.
"""

from __future__ import annotations

import numpy as np

from experiments.registry import Experiment, register


def calibration_trial(seed: int, *, n_los: int, sigma0: float, K: float = -30.0,
                      eta: float = 2.0, d_min: float = 1.0, d_max: float = 20.0) -> dict:
    """One calibration run: LOS links at log-uniform distances, then the fits."""
    from seethrough import Grid, channel

    rng = np.random.default_rng(seed)
    d = np.exp(rng.uniform(np.log(d_min), np.log(d_max), n_los))
    angle = rng.uniform(0.0, 2.0 * np.pi, n_los)
    tx = rng.uniform(-50.0, 50.0, (n_los, 2))
    rx = tx + d[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
    # Line of sight: nothing in the way, so α = 0 on any grid.
    grid = Grid(shape=(1, 1))
    rssi = channel.simulate_rssi(grid, np.zeros((1, 1)), tx, rx, K=K, eta=eta, sigma0=sigma0,
                                 seed=rng)
    K_hat, eta_hat = channel.fit_path_loss(tx, rx, rssi)
    residual = channel.center_rssi(rssi, tx, rx, K=K_hat, eta=eta_hat)
    _, sigma_hat = channel.fit_noise(residual)
    return {
        "method": "least_squares",
        "K_error": K_hat - K,
        "eta_error": eta_hat - eta,
        "sigma0_hat": sigma_hat,
        "sigma0_rel_error": (sigma_hat - sigma0) / sigma0 if sigma0 > 0 else np.nan,
    }


def _plot(df, out_dir):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for sigma0, part in df.groupby("sigma0"):
        g = part.groupby("n_los")["eta_error"].agg(lambda v: float(np.sqrt(np.mean(v**2))))
        ax.loglog(g.index, g.to_numpy(), marker="o", label=f"σ0 = {sigma0:g} dB")
    ax.set_xlabel("line-of-sight links")
    ax.set_ylabel("RMS error of η̂")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    path = out_dir / "channel_calibration.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return [path]


CHANNEL_CALIBRATION = register(Experiment(
    name="channel_calibration",
    trial=calibration_trial,
    grid={"n_los": [5, 10, 20, 50, 100, 200], "sigma0": [1.0, 5.0, 10.25]},
    quick_grid={"n_los": [10, 50], "sigma0": [1.0, 10.25]},
    trials=50,
    quick_trials=3,
    description="Error of the path-loss (K, η) and noise (σ0) fits against the number of "
                "line-of-sight links (Sec. II-B, Fig. 2).",
    plot=_plot,
    group_by=("n_los", "sigma0"),
    metrics=("K_error", "eta_error", "sigma0_hat", "sigma0_rel_error"),
))
