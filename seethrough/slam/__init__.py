"""Mapping with unknown poses: Rao-Blackwellised particle-filter grid SLAM (Sec. III).

``filter``      :func:`run_slam`, :class:`SlamConfig`, :class:`SlamResult` (Eqs. 5-7)
``likelihood``  likelihood-field measurement model and scan matching
``maps``        particle maps shared copy-on-write, compiled scan update
``weights``     log-space weights, L_eff, systematic resampling, map mixing

The odometry motion model and simulated runs are in :mod:`seethrough.odometry`;
recorded ROS bags are read by :mod:`seethrough.bags`.
"""

from __future__ import annotations

from seethrough.slam.filter import SlamConfig, SlamResult, run_slam
from seethrough.slam.weights import (
    effective_sample_size,
    mix_log_odds,
    normalize_log_weights,
    systematic_resample,
)

__all__ = [
    "SlamConfig",
    "SlamResult",
    "effective_sample_size",
    "mix_log_odds",
    "normalize_log_weights",
    "run_slam",
    "systematic_resample",
]
