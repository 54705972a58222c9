"""The `vict` command's contract (docs/design.md §8): subcommands, --help, one-line errors, light start-up."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from conftest import BIN, REPO

VICT = [sys.executable, "-m", "vict.cli"]


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*VICT, *args], capture_output=True, text=True, cwd=REPO, timeout=120)


def test_console_script_is_installed():
    res = subprocess.run([str(BIN / "vict"), "--version"], capture_output=True, text=True)
    assert res.returncode == 0 and res.stdout.startswith("vict ")


@pytest.mark.parametrize("command", ["info", "simulate", "frames", "sfm", "nerf", "fuse", "register", "update", "evaluate"])
def test_every_subcommand_has_help(command):
    res = run(command, "--help")
    assert res.returncode == 0
    assert res.stdout.startswith(f"usage: vict {command}")


def test_usage_error_is_one_line_with_status_2():
    res = run("simulate")
    assert res.returncode == 2
    assert res.stderr.count("\n") == 1 and res.stderr.startswith("vict: error: vict simulate:")


def test_bad_input_is_one_line_without_traceback(tmp_path):
    res = run("info", str(tmp_path / "nothing.nrrd"))
    assert res.returncode == 2
    assert res.stderr.count("\n") == 1 and res.stderr.startswith("vict: error:")
    assert "Traceback" not in res.stderr and "nothing.nrrd" in res.stderr


def test_debug_shows_the_traceback(tmp_path):
    res = run("--debug", "info", str(tmp_path / "nothing.nrrd"))
    assert res.returncode != 0 and "Traceback" in res.stderr


def test_start_up_imports_no_heavy_library():
    code = ("import sys, vict.cli; vict.cli.build_parser(); "
            "heavy = {'torch', 'open3d', 'SimpleITK', 'pycolmap', 'cv2', 'scipy', 'pandas', 'matplotlib', 'snakemake'}; "
            "print(sorted(heavy & set(sys.modules)))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert res.stdout.strip() == "[]"


def test_closed_pipe_ends_quietly(tmp_path):
    """`vict info ... | head` closes the pipe early: exit without a BrokenPipeError traceback."""
    from vict.io import Markups, write_fcsv

    path = tmp_path / "many.fcsv"
    write_fcsv(Markups([f"p{i}" for i in range(20000)], np.zeros((20000, 3))), path)
    proc = subprocess.run(f"{sys.executable} -m vict.cli info {path} | head -n 1", shell=True,
                          capture_output=True, text=True, timeout=120)
    assert proc.stdout.strip() and "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr


def test_ctrl_c_ends_with_one_line_and_status_130(tmp_path):
    """Ctrl-C during a stage (here the simulator, which runs for tens of seconds): status 130, one line, no
    traceback, nothing half-written where the output goes."""
    import signal
    import time

    # A command started in the background by a non-interactive shell (`make test &`, CI) inherits SIGINT
    # ignored, and Python then keeps it ignored: the Ctrl-C would never arrive. Give the child the default.
    proc = subprocess.Popen([*VICT, "simulate", str(tmp_path / "out"), "--seed", "0", "--preset", "tiny"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    # Interrupt once the stage is at work: its scratch folder (.out.*, renamed to out at the end) exists.
    deadline = time.monotonic() + 60
    while not list(tmp_path.glob(".out.*")) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, "the simulator finished before the interrupt; pick a longer stage"
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "vict: interrupted" and "Traceback" not in err
    assert not (tmp_path / "out").exists() and not list(tmp_path.glob(".out.*"))
