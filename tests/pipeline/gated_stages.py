"""The curation stages with a mosaic stage that a test can hold or make fail, task by task, through
files in a control folder beside the run folder (the one channel a test shares with Ray workers in
other processes). Importable by workers: a module of its own, not a test file.

CONTROL/<task id>.hold      the task commits its upstream parts, writes CONTROL/<task id>.pid (its
                            worker's pid) and waits until the hold file is gone (the test kills it)
CONTROL/<task id>.fail      holds N: the next N attempts raise OSError
CONTROL/<task id>.attempts  one line per attempt at the task: its worker's pid and the run folder
                            as the worker saw it
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import ClassVar

from pipeline import parts
from pipeline.stage import RunContext, Stage, Task, TaskResult
from stages import all_stages
from stages.compose_mosaic import MosaicStage


def control_dir(out_dir: Path) -> Path:
    """Where a test steers the gated stages of the run in `out_dir`: beside the run folder."""
    return out_dir.parent / "control"


class GatedMosaic(MosaicStage):
    version: ClassVar[str | None] = "gated-1"

    def run(self, task: Task, ctx: RunContext) -> TaskResult:
        control = control_dir(ctx.out_dir)
        with open(control / f"{task.id}.attempts", "a") as f:
            f.write(f"{os.getpid()}\t{ctx.out_dir}\n")
        hold = control / f"{task.id}.hold"
        if hold.exists():
            parts.wait_for_commits()  # the ingest part is on disk before the worker can be killed
            (control / f"{task.id}.pid.tmp").write_text(str(os.getpid()))
            os.replace(control / f"{task.id}.pid.tmp", control / f"{task.id}.pid")
            deadline = time.monotonic() + 60
            while hold.exists() and time.monotonic() < deadline:
                time.sleep(0.01)
        fail = control / f"{task.id}.fail"
        if fail.exists() and (left := int(fail.read_text())) > 0:
            fail.write_text(str(left - 1))
            raise OSError(f"simulated I/O error ({left - 1} more to come)")
        return super().run(task, ctx)


def gated_stages() -> list[Stage]:
    return [GatedMosaic() if s.name == "mosaic" else s for s in all_stages()]
