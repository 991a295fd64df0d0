"""How imitable a recording's pilot is in closed loop: per episode, the image steps before the
distance to the target first falls (the closed loop's no-progress rule ends an episode after 9
without a fall), and the height of the terminal (LAND) frame. Prints figures; asserts nothing.

    .venv/bin/python scripts/pilot_figures.py data/benchmark/train
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from aerialvla.formats.traveluav.layout import IMAGE_EVERY  # noqa: E402
from aerialvla.formats.traveluav.reader import discover_trajectories, read_log_ticks, read_mark_target  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recording", type=Path, help="a folder in the TravelUAV layout (MAP/UUID/ trajectories)")
    args = ap.parse_args()
    steps, heights = [], []
    for ref in discover_trajectories(args.recording):
        _, target = read_mark_target(ref.path)
        ticks = [t for t in read_log_ticks(ref.path) if t.tick % IMAGE_EVERY == 0]
        d = np.linalg.norm(np.array([t.position for t in ticks]) - np.array(target), axis=1)
        falls = np.nonzero(np.diff(d) < 0)[0]
        steps.append(int(falls[0]) + 1 if len(falls) else len(d))
        heights.append(-ticks[-1].position[2])  # above z = 0, the embedded ground
    if not steps:
        sys.exit(f"error: no trajectory folders under {args.recording}")
    print(f"{args.recording}: {len(steps)} episodes")
    print(f"  image steps before the distance to the target first falls: min {min(steps)}, median "
          f"{statistics.median(steps):g}, max {max(steps)}; {sum(s >= 9 for s in steps)} episodes need 9 or more")
    print(f"  terminal frame height: min {min(heights):.2f} m, median {statistics.median(heights):.2f} m, "
          f"max {max(heights):.2f} m")


if __name__ == "__main__":
    main()
