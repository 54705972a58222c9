"""HU values the study's rules share (docs/design.md §6).

The config keys ``update.tau_hu`` and ``evaluate.tau_hu`` change the threshold for a study; these are
their defaults, and the value every library function falls back to.
"""

__all__ = ["TAU_HU", "AIR_HU"]

TAU_HU = -300.0
"""Cavity / tissue threshold tau, HU: tissue is ``I > tau`` (``M_pCT``), cavity ``I <= tau``."""

AIR_HU = -1000.0
"""HU given to tissue the update removes (air)."""
