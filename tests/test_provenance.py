"""Provenance records: the config's hash and the software versions behind a run."""

from __future__ import annotations

import json
from importlib import metadata

from conftest import REPO

from vict.provenance import config_hash, write_provenance


def test_config_hash_is_canonical_and_sensitive():
    a = {"nerf": {"seed": 0, "preset": "default"}, "sides": ["L", "R"]}
    b = {"sides": ["L", "R"], "nerf": {"preset": "default", "seed": 0}}
    assert config_hash(a) == config_hash(b) and len(config_hash(a)) == 64
    assert config_hash(a) != config_hash({**a, "nerf": {"seed": 1, "preset": "default"}})


def test_write_provenance_lists_versions_and_the_config(tmp_path):
    cfg = {"nerf": {"seed": 0}}
    rec = write_provenance(cfg, REPO, tmp_path / "p.json", tmp_path / "p.csv")
    on_disk = json.loads((tmp_path / "p.json").read_text())
    assert on_disk["config"] == cfg and on_disk["config_sha256"] == config_hash(cfg) == rec["config_sha256"]
    assert on_disk["packages"]["numpy"] == metadata.version("numpy")
    assert f"numpy,{metadata.version('numpy')}" in (tmp_path / "p.csv").read_text().splitlines()
    assert on_disk["machine"]["cores"] >= 1 and on_disk["python"].count(".") == 2
