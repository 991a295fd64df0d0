"""Closed-loop evaluation: fly policies through the AirSim client and score them as the TravelUAV
benchmark does (NE, SR, OSR, SPL), writing results in the benchmark's own layout.

episodes (what is flown) -> client (public AirSim RPC) -> control (the two control modes) ->
loop (one episode) -> evaluate (workers, resume, faults) -> results / metrics / report / rrd;
registry (`load_policy`) builds the policies a spec names: baselines, expert, or a checkpoint.
"""
