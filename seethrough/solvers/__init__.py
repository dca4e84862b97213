"""Fast custom solvers, validated against the cvxpy formulations.

``tv``   total-variation minimisation, every variant of ``formulations.tv`` (Eq. 16-18)
``bcs``  Bayesian compressive sensing with EM hyper-parameters (Eq. 11, 15; Algorithm 1)

Both return :class:`seethrough.Solution` (``bcs`` a :class:`seethrough.BCSSolution`).
"""

from __future__ import annotations

# Imported eagerly: the functions share their names with their modules, and a lazy
# attribute would be shadowed by the submodule as soon as it is imported.
from seethrough.solvers.bcs import bcs
from seethrough.solvers.tv import tv

__all__ = ["tv", "bcs"]
