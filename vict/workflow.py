"""Helpers for the thin Snakemake scripts in ``scripts/``."""

from __future__ import annotations

import logging
import sys

__all__ = ["log_to", "nerf_config"]


def log_to(path: str) -> None:
    """Send stderr and vict's logging to the rule's log file (appended, line-buffered)."""
    stream = open(path, "a", buffering=1)  # noqa: SIM115 - lives as long as the job
    sys.stderr = stream
    logging.basicConfig(level=logging.INFO, stream=stream, force=True,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.captureWarnings(True)


def nerf_config(params: dict):
    """The NeRF stage's :class:`~vict.recon.nerf_stage.NerfConfig` from the config's ``nerf`` section.

    ``preset`` picks the base settings; every other non-null key overrides the field of that name.
    """
    import dataclasses

    from vict.recon.nerf_stage import preset

    params = dict(params)
    base = preset(params.pop("preset", "default"))
    return dataclasses.replace(base, **{k: v for k, v in params.items() if v is not None})
