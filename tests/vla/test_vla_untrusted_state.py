"""`train --resume` reads a state folder a user may not have written: optim.pt goes through the
safe unpickler and state.json may only name a state folder of OUT."""

import json
import os
import shutil

import pytest
import torch
from vla_factory import tiny_config

from aerialvla.vla import training
from aerialvla.vla.training import TrainingRunError, train


class _Crash(Exception):
    pass


class _Payload:
    """Unpickling this calls os.makedirs(marker): what a crafted optim.pt could run."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return os.makedirs, (self.marker,)


@pytest.fixture(scope="module")
def unfinished(trained, tiny_run, tmp_path_factory):
    """An OUT folder killed after the state of step 4 (tests copy it)."""
    out = tmp_path_factory.mktemp("unfinished") / "out"
    shutil.copytree(trained / "features", out / "features")
    real = training.save_state

    def crash_after_step_4(out_dir, step, *args, **kwargs):
        real(out_dir, step, *args, **kwargs)
        if step == 4:
            raise _Crash

    training.save_state = crash_after_step_4
    try:
        with pytest.raises(_Crash):
            train(tiny_config(epochs=2.0), [tiny_run], out, progress=False)
    finally:
        training.save_state = real
    assert json.loads((out / "state.json").read_text())["state"] == "state-0000004"
    return out


def _resume(out, tiny_run):
    return train(tiny_config(epochs=2.0), [tiny_run], out, progress=False, resume=True)


def test_a_crafted_optimizer_state_is_refused_without_running_its_code(unfinished, tiny_run, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(unfinished, out)
    marker = tmp_path / "the-payload-ran"
    state = out / "state-0000004"
    saved = torch.load(state / "optim.pt", weights_only=True)  # what save_state writes loads safely
    torch.save({**saved, "optimizer": _Payload(str(marker))}, state / "optim.pt")
    with pytest.raises(TrainingRunError, match=r"^cannot resume from .*state-0000004 \(optim.pt holds more than "
                                                r"tensors and plain values\); pass --force to start over$"):
        _resume(out, tiny_run)
    assert not marker.exists()


@pytest.mark.parametrize("name", ["../elsewhere", "ABSOLUTE", "state-0000004/..", "features", "state-4"])
def test_a_state_pointer_naming_anything_but_a_state_folder_of_out_is_refused(unfinished, tiny_run, tmp_path, name):
    out = tmp_path / "run" / "out"
    shutil.copytree(unfinished, out)
    elsewhere = tmp_path / "run" / "elsewhere"
    shutil.copytree(out / "state-0000004", elsewhere)  # a loadable state outside OUT
    name = str(elsewhere.resolve()) if name == "ABSOLUTE" else name
    (out / "state.json").write_text(json.dumps({"state": name, "step": 4}))
    with pytest.raises(TrainingRunError, match=r"state.json names .*, not a state folder of .* \(state-NNNNNNN\)"):
        _resume(out, tiny_run)
    (out / "state.json").write_text("[1, 2]")
    with pytest.raises(TrainingRunError, match=r"state.json is not a state pointer"):
        _resume(out, tiny_run)
