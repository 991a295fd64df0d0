"""Exports of a curated run into other tools' formats (LeRobot v3). They read the run's Parquet
shards only, after `validate` passed, and never change the run."""
