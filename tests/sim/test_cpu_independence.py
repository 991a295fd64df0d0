"""A recording, and its curation, is the same bytes on every x86-64 CPU (issue 14).

numpy picks its vector kernels when it is imported (NPY_DISABLE_CPU_FEATURES turns targets off),
OpenBLAS picks its kernels by CPU at load (OPENBLAS_CORETYPE overrides it), OpenCV dispatches on its
own (OPENCV_CPU_DISABLE), and glibc's libm runs FMA or non-FMA code by CPU (GLIBC_TUNABLES masks
the features; other C libraries ignore it). So two short episodes are recorded twice, each in a
fresh interpreter: once as this CPU runs them, once with all of these sent down other paths; every
file must have the same bytes. The second child reports which numpy targets it really had, so a
renamed variable cannot make the test pass without doing anything.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import aerialvla

REPO = Path(aerialvla.__file__).resolve().parents[1]

RECORD = """
import json, sys
from pathlib import Path
import cv2
from aerialvla.sim import simulate as sim
from aerialvla.sim.pilot import PilotProfile

try:
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
except ImportError:  # numpy 1.x
    from numpy.core._multiarray_umath import __cpu_dispatch__, __cpu_features__
tiny = sim.EpisodeProfile(
    start_distance=(20.0, 25.0),
    pilot=PilotProfile(speed=(6.0, 8.0), altitude=(10.0, 11.0), climb_rate=(3.0, 3.0), descent_rate=(3.0, 3.0),
                       reaction_delay=(0.5, 1.0), hover=(0.3, 0.3), ceiling=11.0))
report = sim.simulate(Path(sys.argv[1]), ["CityBlocks"], 2, 11, 1, progress=False, profile=tiny)
# OpenCV marks a dispatched feature *NAME, and one it will not use NAME?.
print(json.dumps({"written": len(report.written),
                  "targets": [t for t in __cpu_dispatch__ if __cpu_features__.get(t)],
                  "opencv": [f for f in cv2.getCPUFeaturesLine().split() if f[0] == "*" and f[-1] != "?"]}))
"""

# OpenCV's dispatched optimisations, named as cv2.getCPUFeaturesLine() prints them.
OPENCV_OFF = "SSSE3,SSE4.1,POPCNT,SSE4.2,AVX,FP16,AVX2,FMA3,AVX_VNNI,AVX512-SKX,AVX512-CLX"
# libm's FMA code needs AVX2 and FMA; glibc names them so since 2.33 (older ones ignore these).
GLIBC_NO_FMA = "glibc.cpu.hwcaps=-AVX2,-FMA,-AVX512F,-AVX512DQ,-AVX512VL,-AVX512BW"
CPU_VARIABLES = ("NPY_DISABLE_CPU_FEATURES", "NPY_ENABLE_CPU_FEATURES", "OPENBLAS_CORETYPE", "OPENCV_CPU_DISABLE",
                 "GLIBC_TUNABLES")


def _child_env(env: dict[str, str]) -> dict[str, str]:
    """This environment without any CPU setting, plus `env`, importing this checkout."""
    base = {k: v for k, v in os.environ.items() if k not in CPU_VARIABLES}
    path = [str(REPO), *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))]
    return {**base, **env, "PYTHONPATH": os.pathsep.join(path)}


def record(out: Path, env: dict[str, str]) -> dict:
    """Record in a fresh interpreter that imports this checkout, with `env` as its only CPU settings."""
    done = subprocess.run([sys.executable, "-c", RECORD, str(out)], env=_child_env(env), capture_output=True,
                          text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def curate(source: Path, out: Path, env: dict[str, str]) -> None:
    """`aerialvla-data curate` of `source` in a fresh interpreter with `env` as its only CPU settings."""
    done = subprocess.run([sys.executable, "-m", "aerialvla.cli", "curate", "--source", str(source), "--out", str(out),
                           "--card-dir", str(out.parent / f"{out.name}-cards"), "--workers", "1", "--quiet"],
                          env=_child_env(env), capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr[-3000:]


def tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def other_paths(targets: list[str]) -> dict[str, str]:
    """numpy (its dispatch `targets` off), OpenBLAS, OpenCV and libm all on other code than this CPU's."""
    return {"NPY_DISABLE_CPU_FEATURES": " ".join(targets), "OPENBLAS_CORETYPE": "Nehalem",
            "OPENCV_CPU_DISABLE": OPENCV_OFF, "GLIBC_TUNABLES": GLIBC_NO_FMA}


@pytest.mark.slow
def test_a_recording_and_its_curation_do_not_depend_on_the_vector_unit(tmp_path):
    native = record(tmp_path / "native", {})
    if not native["targets"]:
        pytest.skip("this CPU has none of numpy's dispatch targets above its baseline: "
                    "there is no other vector path to compare with")
    other = record(tmp_path / "other", other_paths(native["targets"]))
    assert other["targets"] == [], "NPY_DISABLE_CPU_FEATURES did not take numpy off its vector targets"
    assert other["opencv"] == [], "OPENCV_CPU_DISABLE did not take OpenCV off its dispatched code"
    assert native["written"] == other["written"] == 2
    a, b = tree(tmp_path / "native"), tree(tmp_path / "other")
    assert a.keys() == b.keys() and sum(k.endswith(".png") for k in a) > 200
    differ = sorted(k for k in a if a[k] != b[k])
    assert not differ, f"{len(differ)} of {len(a)} files differ, e.g. {differ[:5]}"
    # the curation of one recording (mosaic resize and JPEG, hints, geometry, shards) on both paths
    curate(tmp_path / "native", tmp_path / "run-native", {})
    curate(tmp_path / "native", tmp_path / "run-other", other_paths(native["targets"]))
    a, b = tree(tmp_path / "run-native"), tree(tmp_path / "run-other")
    assert a.keys() == b.keys() and sum(k.startswith("shards/") for k in a) == 2  # Parquet + MCAP of the one split
    differ = sorted(k for k in a if a[k] != b[k])
    assert not differ, f"{len(differ)} of {len(a)} curated files differ, e.g. {differ[:5]}"
