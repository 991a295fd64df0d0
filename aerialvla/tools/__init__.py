"""Tools that read a finished run folder (data card, validate, viz, inspect); they change no
shard and import formats, the kernel and the engine only."""
