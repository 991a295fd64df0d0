"""Per-step cost of the closed loop without the policy, against its floor: the bare `simGetImages`
call for the same two views (front and down Scene PNG, 256x256) through the real `cosysairsim`
client to an embedded server in its own process (as `aerialvla-data eval` runs it).

One loop step, as `aerialvla.eval.loop` runs it: the two views; decoding them and the mosaic JPEG;
the hint and the prompt; parsing the action text; flying it with the `paper` control (five
velocity commands of 0.6 s and five state + IMU readings: a 3 m forward step at 1 m/s); writing
the step's five log records and two PNGs. The vehicle cruises at 40 m over ForestPark (above every
tree), so nothing collides. Prints ms per step for each part and the ratio to the floor; asserts
nothing.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

from aerialvla.eval.client import CAMERA_FOLDERS, connect
from aerialvla.eval.control import execute
from aerialvla.eval.servers import EmbeddedServer
from aerialvla.formats.traveluav.benchmark_results import EvalEpisodeWriter
from aerialvla.formats.traveluav.png import decode_png
from aerialvla.kernel.actions import dequantize, parse_action_text, preset
from aerialvla.kernel.geometry import quat_from_euler
from aerialvla.kernel.hints import hint_at
from aerialvla.kernel.mosaic import mosaic_jpeg
from aerialvla.kernel.prompt import build_prompt

ACTION = "58 49 49"  # 2.96 m forward, level, no turn


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--map", default="ForestPark")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--altitude", type=float, default=40.0)
    args = ap.parse_args()

    server = EmbeddedServer.start(args.map)
    link = connect(server.host, server.port)
    space = preset("paper")
    target = (150.0, 0.0, 0.0)
    parts = {"images": 0.0, "mosaic": 0.0, "prompt": 0.0, "control": 0.0, "write": 0.0}
    try:
        start = link.start_episode((-100.0, 0.0, -args.altitude), tuple(quat_from_euler(0, 0, 0).tolist()), [])
        link.images()  # warm-up
        t0 = time.perf_counter()
        for _ in range(args.steps):
            link.client.simGetImages(link.requests)
        floor = (time.perf_counter() - t0) / args.steps
        link.start_episode((-100.0, 0.0, -args.altitude), tuple(quat_from_euler(0, 0, 0).tolist()), [])
        now = start
        with tempfile.TemporaryDirectory() as tmp:
            writer = EvalEpisodeWriter(Path(tmp))
            index = 0
            for _ in range(args.steps):
                t = time.perf_counter()
                front, down = link.images()
                t1 = time.perf_counter()
                mosaic_jpeg(decode_png(front), decode_png(down), size=224, mode="direct", quality=95)
                t2 = time.perf_counter()
                _, _, hint = hint_at(now.position, now.orientation, target)
                build_prompt(hint, "a red car parked on the road")
                bins, _ = parse_action_text(ACTION)
                t3 = time.perf_counter()
                samples = execute(link, "paper", tuple(float(v) for v in dequantize(bins, space)), now,
                                  lambda s: s.collided)
                t4 = time.perf_counter()
                for s in samples:
                    index += 1
                    writer.write_log(index, s.record(index, start.time_ns))
                for name, png in zip(CAMERA_FOLDERS.values(), (front, down)):
                    writer.write_png(name, index, png)
                t5 = time.perf_counter()
                now = samples[-1]
                for key, dt in zip(parts, (t1 - t, t2 - t1, t3 - t2, t4 - t3, t5 - t4)):
                    parts[key] += dt
            assert not any(s.collided for s in samples), "the benchmark flight collided"
    finally:
        link.close()
        server.stop()
    step = sum(parts.values()) / args.steps
    print(f"map {args.map}, {args.steps} steps of {ACTION!r} (paper control, 1 m/s) at {args.altitude:g} m; "
          f"flew {math.dist(start.position, now.position):.1f} m")
    print(f"floor: simGetImages(front, down)   {floor * 1e3:7.1f} ms/call")
    for key, total in parts.items():
        print(f"  {key:<8} {total / args.steps * 1e3:7.1f} ms/step")
    print(f"loop step without the policy       {step * 1e3:7.1f} ms/step  = {step / floor:.2f} x the floor "
          f"({1 / step:.1f} steps/s)")


if __name__ == "__main__":
    main()
