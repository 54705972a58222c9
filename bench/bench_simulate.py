"""Benchmark: `vict simulate` wall time per preset (targets: default under 60 s, tiny in seconds on 2 cores)."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from common import peak_rss_mb, row, timer, write  # noqa: E402

from vict.simulate.specimen import simulate_specimen  # noqa: E402


def main() -> None:
    rows = []
    for preset, target in (("tiny", 10.0), ("default", 60.0)):
        with tempfile.TemporaryDirectory() as tmp, timer() as t:
            summary = simulate_specimen(Path(tmp) / "spec", seed=1, preset=preset)
        rows.append(row(f"simulate {preset}: wall", round(t(), 2), "s", target=target,
                        note=f"CT {'x'.join(map(str, summary['ct_shape_zyx'][::-1]))} voxels at {summary['spacing_mm']} mm; "
                             f"6 videos of {summary['videos']['complete_L']['frames']} frames"))
        for stage, key in (("phantom and scope paths", "phantom_s"), ("CTs and truth volumes (videos rendering beside)", "ct_s"),
                           ("until the last video is written", "videos_done_s")):
            rows.append(row(f"simulate {preset}: {stage}", summary["timings"][key], "s"))
        if preset == "default":
            for interval, sides in summary["removed_ml"].items():
                if interval == "pre":
                    continue
                for side, vol in sides.items():
                    rows.append(row(f"removed tissue {interval} {side}", round(vol["cumulative_ml"], 2), "mL",
                                    note="cumulative, default preset, seed 1"))
    rows.append(row("peak RSS", round(peak_rss_mb()), "MB"))
    write("simulate", rows)


if __name__ == "__main__":
    main()
