"""The paper's parameter values, in one place (Sec. VI and VIII).

Every function that needs one of these takes it as a keyword argument whose
default comes from here, so that a user changes a default in one place and a
reader finds where each number comes from.
"""

from __future__ import annotations

# --- Algorithm 1 (BCS), Sec. VI simulations -------------------------------------------
ALPHA_TH_SIM = 0.2
"""α_th, threshold turning α̂ into x̂ in the simulations (Sec. VI)."""
ALPHA_TH_REAL = 7.0
"""α_th used with the real data (Sec. VIII)."""
ZETA = 0.2
"""ζ̂, correlation length of the prior (metres; the paper's unit-cell grid, Sec. VI)."""
SIGMA0_INIT = 0.0
"""σ_init,comm for noiseless simulations (Sec. VI); set to σ0 with noisy data."""
SIGMA0_INIT_REAL = 10.34
"""σ_init,comm used with the real data (Sec. VIII)."""
SIGMA_CELL_INIT = 1.0
"""σ_init,cell (Sec. VI and VIII)."""
TAU_MAX = 150
"""τ_max, EM iteration cap (noiseless simulations, Sec. VI)."""
TAU_MAX_NOISY = 500
"""τ_max with noisy measurements (Sec. VI)."""
EM_TOL = 1e-3
"""tol of Algorithm 1: stop when max_k |log(σₖ^(τ+1)/σₖ^τ)| < tol."""

# --- Occupancy grid (Sec. III-IV) ------------------------------------------------------
PSI_TH = 1.0
"""ψ_th, log-odds threshold splitting free / occupied / unknown (not given in the paper;
|ψ| ≥ 1 means a posterior of at least e/(1+e) ≈ 0.73 either way)."""

# --- Sampling (Sec. VI-VII) --------------------------------------------------------------
N_POSITIONS = 256
"""card(P): admissible positions on the square route around the map (Sec. VII)."""
INITIAL_RATE = 3.0
"""Initial random measurements before adaptive collection, percent of the map (Sec. VII)."""

# --- Channel (Sec. II-B, Fig. 2) ---------------------------------------------------------
PATH_LOSS_K = -30.0
"""Default path-loss constant K (dBm at 1 m) for simulation."""
PATH_LOSS_ETA = 2.0
"""Default path-loss exponent η for simulation (free space)."""
SIGMA0_MEASURED = 10.25
"""σ̂₀ of the Gaussian fit to measured multipath noise (Fig. 2), dB."""

# --- Laser scanner: Hokuyo URG (Sec. VIII) -----------------------------------------------
LASER_RANGE_MAX = 5.6
"""Maximum range, metres."""
LASER_FOV_DEG = 240.0
"""Scanning angle, degrees."""
LASER_KEEP_DEG = 60.0
"""Readings beyond ±60° discarded in the experiment to ignore the antenna (Sec. VIII)."""
