"""The embedded simulator: a static procedural world, a ray-casting renderer, a kinematic
multirotor and an AirSim-compatible RPC server (see the modules)."""
