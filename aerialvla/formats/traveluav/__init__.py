"""The TravelUAV on-disk layout, one module per kind of user, so that a curation stage's code
fingerprint (its import closure, pipeline/hashing.py) holds the reader it runs and none of the
writers:

- `layout`: the layout's names and constants, and the records the reader and the writers share
- `reader`: reading a source folder (the curation, the evaluation's episode sets, DAgger)
- `splits`: the split files and the split each trajectory belongs to
- `png`: PNG header parsing and decoding
- `recording`: writing recordings and their split files (the simulator, DAgger)
- `benchmark_results`: writing the closed-loop evaluation's output in the benchmark's layout

This file imports nothing: it runs for every importer of a submodule.
"""
