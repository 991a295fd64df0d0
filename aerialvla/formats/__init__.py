"""The file formats: the TravelUAV layout, the shards (Parquet, MCAP), the run manifest, the
curation config and the input settings; they import the kernel and the engine, nothing above."""
