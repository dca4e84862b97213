"""seethrough: see-through obstacle mapping from laser scans and wireless RSSI.

The method is Gonzalez-Ruiz, Ghaffarkhah and Mostofi, "An Integrated
Framework for Obstacle Mapping with See-Through Capabilities using Laser and
Wireless Channel Measurements".  Sub-modules, one concept each:

``grid``          the workspace grid W and world <-> cell conversion
``rays``          the ray matrix Φ (Eq. 1-2)
``channel``       RSSI model, path-loss fit, centring, noise fit
``sampling``      admissible positions, random and coordinated routes
``maps``          built-in binary maps and map loaders
``measurements``  the measurement CSV format
``operators``     difference operators, cell restriction, correlation S
``solvers``       fast TV and BCS solvers
``laser``         laser scans and occupancy-grid mapping (Sec. III)
``rosmap``        ROS map_server YAML + PGM / OccupancyGrid input and output
``pipeline``      Algorithms 1 and 2 end to end
``planning``      adaptive choice of the next TX/RX pair (Sec. VII)
``slam``          Rao-Blackwellised particle-filter grid SLAM
``odometry``      odometry motion model and drifting simulated odometry
``bags``          ROS 1 / ROS 2 bags (LaserScan, Odometry, RSSI) via rosbags
``zeta``          correlation length ζ̂ from sample maps (Eq. 12)
``scenario``      scenario files for ``seethrough map``
"""

from __future__ import annotations

import importlib
from typing import Any

from seethrough.grid import Grid, as_grid
from seethrough.solution import (
    STATUSES,
    USABLE_STATUSES,
    BCSSolution,
    ConvergenceWarning,
    InconsistentDataWarning,
    Solution,
)

__version__ = "0.1.0"

# Public names that live in modules loaded on first use (keeps `import seethrough`
# light and free of optional heavy imports).
_LAZY = {
    "ray_matrix": "seethrough.rays",
    "read_ros_map": "seethrough.rosmap",
    "write_ros_map": "seethrough.rosmap",
    "read_measurements": "seethrough.measurements",
    "write_measurements": "seethrough.measurements",
    "builtin_map": "seethrough.maps",
    "load_map": "seethrough.maps",
    "simulate_rssi": "seethrough.channel",
    "run_scenario": "seethrough.pipeline",
    "load_scenario": "seethrough.scenario",
    "estimate_zeta": "seethrough.zeta",
}
_SUBMODULES = {
    "channel", "sampling", "maps", "measurements", "operators", "solvers", "laser",
    "rosmap", "pipeline", "planning", "slam", "rays", "grid", "solution", "cli", "zeta",
    "bags", "plotting", "scenario", "odometry", "correlation", "defaults", "outputs",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    if name in _SUBMODULES:
        return importlib.import_module(f"seethrough.{name}")
    msg = f"module 'seethrough' has no attribute {name!r}"
    raise AttributeError(msg)


__all__ = [
    "Grid",
    "as_grid",
    "Solution",
    "BCSSolution",
    "STATUSES",
    "USABLE_STATUSES",
    "ConvergenceWarning",
    "InconsistentDataWarning",
    *_LAZY,
]
