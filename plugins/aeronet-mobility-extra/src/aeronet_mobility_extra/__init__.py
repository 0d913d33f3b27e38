"""Random waypoint and Gauss-Markov mobility models as AeroNet ``mobility`` plugins.

Both are registered through the ``aeronet.mobility`` entry-point group (see ``pyproject.toml``)
and move individual users only: groups of the scenario's layout are ignored (every user is an
individual, ``user_group`` is all -1 and ``rp_xy_m`` has shape ``(E, 0, 2)``).
"""

from __future__ import annotations

__version__ = "0.1.0"
