import pytest

from aerialvla.eval.registry import load_policy
from aerialvla.kernel.mosaic import mosaic_jpeg
from aerialvla.policy import CheckpointError, Observation, PolicySpecError
import numpy as np

from pipeline.hashing import source_closure


def test_unknown_spec_and_a_file_are_refused_with_named_errors(tmp_path):
    with pytest.raises(PolicySpecError, match="unknown policy 'walk'"):
        load_policy("walk")
    f = tmp_path / "weights.bin"
    f.write_bytes(b"x")
    with pytest.raises(CheckpointError, match="is a file, not a checkpoint folder"):
        load_policy(str(f))


def test_observation_decodes_the_shard_jpeg():
    front = np.full((256, 256, 3), (0, 0, 255), np.uint8)  # BGR red
    down = np.full((256, 256, 3), (255, 0, 0), np.uint8)  # BGR blue
    jpeg = mosaic_jpeg(front, down, size=224, mode="direct", quality=95)
    obs = Observation(step=0, image_jpeg=jpeg, prompt="p", hint="")
    rgb = obs.image_rgb()
    assert rgb.shape == (224, 224, 3)
    assert (rgb[:100, :, 0] > 240).all() and (rgb[124:, :, 2] > 240).all()  # red over blue, RGB order


def test_the_interface_imports_no_policy_implementation():
    # the implementations import the interface: the other way round would be an import cycle
    closure = source_closure("aerialvla.policy", ("aerialvla", "pipeline"))
    assert not [m for m in closure if m.startswith(("aerialvla.eval", "aerialvla.vla"))], sorted(closure)
