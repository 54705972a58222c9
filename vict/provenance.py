"""What produced a study's results: software versions, the machine, the code's commit and the config's hash.

Written by rule ``provenance`` into ``results/provenance.json`` (and the package list as CSV for the
report), so that every table and figure can be traced to the versions and the exact configuration
behind it. The config's hash is the SHA-256 of its canonical JSON (keys sorted), so two runs share a
hash exactly when every setting, defaults included, is the same.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["config_hash", "provenance", "write_provenance"]


def config_hash(config: dict[str, Any]) -> str:
    """SHA-256 of the config's canonical JSON (sorted keys, no whitespace)."""
    text = json.dumps(config, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def _git(repo: Path, *args: str) -> str | None:
    try:
        res = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return res.stdout.strip() if res.returncode == 0 else None


def _cpu() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            return next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def provenance(config: dict[str, Any], repo: str | os.PathLike) -> dict[str, Any]:
    """The provenance record: ``config_sha256``, ``vict`` (version, git commit, dirty), ``python``,
    ``platform``, ``machine`` (cores, CPU, GPU if torch sees one) and ``packages`` {name: version}
    of every distribution installed in the environment."""
    import vict

    repo = Path(repo)
    packages = {}
    for dist in metadata.distributions():
        name = dist.metadata.get("Name")
        if name:
            packages[name.lower()] = dist.version
    gpu = None
    try:
        import torch

        if torch.cuda.is_available():
            gpu = torch.cuda.get_device_name(0)
    except Exception:  # noqa: BLE001 - torch missing or broken: no GPU to report
        gpu = None
    status = _git(repo, "status", "--porcelain", "--untracked-files=no")
    return {
        "config_sha256": config_hash(config),
        "vict": {"version": vict.__version__, "commit": _git(repo, "rev-parse", "HEAD"),
                 "dirty": bool(status) if status is not None else None},
        "python": platform.python_version(),
        "platform": platform.platform(),
        "machine": {"cores": os.cpu_count(), "cpu": _cpu(), "gpu": gpu},
        "packages": dict(sorted(packages.items())),
    }


def write_provenance(config: dict[str, Any], repo: str | os.PathLike, out_json: str | os.PathLike,
                     out_csv: str | os.PathLike | None = None) -> dict[str, Any]:
    """:func:`provenance` to ``out_json`` (and the packages to ``out_csv``), atomically."""
    from vict.fsutil import atomic_file

    rec = provenance(config, repo)
    with atomic_file(out_json) as tmp:
        tmp.write_text(json.dumps({**rec, "config": config}, indent=2, default=str))
    if out_csv is not None:
        with atomic_file(out_csv) as tmp:
            tmp.write_text("package,version\n" + "".join(f"{k},{v}\n" for k, v in rec["packages"].items()))
    return rec
