"""Round-trip cost of one simGetImages call to the embedded simulator through the real `cosysairsim`
client: four cameras' Scene as PNG plus the front camera's float DepthPerspective (the TravelUAV
observation minus the down camera). Prints ms per call and frames/s, and the in-process render cost
of the same images for comparison; asserts nothing.
"""

from __future__ import annotations

import argparse
import time

import cosysairsim as airsim

from aerialvla.sim.cameras import load_camera_table
from aerialvla.sim.maps import build_world
from aerialvla.sim.render import DEPTH_PERSPECTIVE, SCENE, render
from aerialvla.sim.server import SimServer

SCENE_CAMERAS = ("FrontCamera", "LeftCamera", "RightCamera", "RearCamera")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--map", default="CityBlocks")
    ap.add_argument("--calls", type=int, default=20)
    ap.add_argument("--altitude", type=float, default=30.0, help="metres above the start point")
    args = ap.parse_args()

    world = build_world(args.map)
    requests = [airsim.ImageRequest(c, airsim.ImageType.Scene, False, True) for c in SCENE_CAMERAS]
    requests.append(airsim.ImageRequest("FrontCamera", airsim.ImageType.DepthPerspective, True, False))
    with SimServer(world, port=0) as server:
        server.start()
        client = airsim.MultirotorClient(port=server.address[1], timeout_value=60)
        start = server.api.start_position
        client.simSetVehiclePose(airsim.Pose(airsim.Vector3r(float(start[0]), float(start[1]),
                                                             float(start[2]) - args.altitude)), True)
        client.simGetImages(requests)  # warm-up: ray tables, sockets
        t0 = time.perf_counter()
        for _ in range(args.calls):
            responses = client.simGetImages(requests)
        rpc_s = (time.perf_counter() - t0) / args.calls
        client.client.close()

        state = server.api.vehicle.state
        cameras = load_camera_table()
        t0 = time.perf_counter()
        for _ in range(args.calls):
            for c in SCENE_CAMERAS:
                render(world, state.position, state.orientation, cameras[c],
                       [SCENE, DEPTH_PERSPECTIVE] if c == "FrontCamera" else [SCENE])
        render_s = (time.perf_counter() - t0) / args.calls

    png_kb = sum(len(r.image_data_uint8) for r in responses[:4]) / 4 / 1024
    print(f"map {args.map}, altitude {args.altitude:g} m, {args.calls} calls of simGetImages "
          f"(4 x Scene PNG {responses[0].width}x{responses[0].height}, ~{png_kb:.0f} KiB each, "
          f"+ 1 x float DepthPerspective)")
    print(f"round trip   {rpc_s * 1e3:8.1f} ms/call  {1 / rpc_s:6.2f} calls/s  {len(requests) / rpc_s:6.1f} frames/s")
    print(f"render only  {render_s * 1e3:8.1f} ms/call  (RPC, PNG encoding and transfer: "
          f"{(rpc_s - render_s) * 1e3:.1f} ms/call)")


if __name__ == "__main__":
    main()
