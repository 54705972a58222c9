"""Helpers for the thin Snakemake scripts in ``scripts/``."""

from __future__ import annotations

import logging
import sys

__all__ = ["log_to"]


def log_to(path: str) -> None:
    """Send stderr and vict's logging to the rule's log file (appended, line-buffered)."""
    stream = open(path, "a", buffering=1)  # noqa: SIM115 - lives as long as the job
    sys.stderr = stream
    logging.basicConfig(level=logging.INFO, stream=stream, force=True,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.captureWarnings(True)
