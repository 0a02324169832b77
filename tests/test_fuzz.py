"""The fuzz suite of issue #15: hypothesis draws structured mutations of every input kind
(tests/hostile.py: PCD ascii/binary/binary_compressed, PLY, KITTI .bin, .npy, camera.yaml,
masks, images, init.yaml, mmdetection3d pkl, ROS1 and ROS2 sqlite3/mcap bags, KITTI raw and object
folders, --out paths) and runs ``icpnp calibrate`` on each in a forked child under limits.

Every case must keep the contract (:func:`hostile.violations`): exit 0, 1 or 2; exit 2 with one
stderr line naming the broken file; no traceback; peak RSS under 1 GB; no hang; inputs and the
previous good result untouched. The run is deterministic (derandomized, a fixed number of
examples per input kind, no deadline: time is bounded by the contract's own limit) and takes
about two minutes on two cores; ``python benchmarks/fuzz.py`` is the long run.
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, Phase, given, note, settings
from hypothesis import strategies as st

import hostile

EXAMPLES_PER_KIND = 12
"""Cases per seed: 12 seeds x 12 = 144 cases, about two minutes."""

SEEDS = [
    "folder-pcd-binary",
    "folder-pcd-ascii",
    "folder-pcd-compressed",
    "folder-ply",
    "folder-bin",
    "folder-npy",
    "mmdet3d",
    "bag-ros1",
    "bag-sqlite3",
    "bag-mcap",
    "kitti-raw",
    "kitti-object",
]

FUZZ = settings(
    max_examples=EXAMPLES_PER_KIND,
    derandomize=True,
    database=None,
    deadline=None,
    phases=(Phase.explicit, Phase.generate),  # a failure is reported as found, not shrunk
    suppress_health_check=list(HealthCheck),
)


@pytest.mark.slow
@pytest.mark.parametrize("seed_name", SEEDS)
@FUZZ
@given(data=st.data())
def test_hostile_inputs_keep_the_contract(
    cli_server, hostile_seeds, tmp_path_factory, seed_name, data
):
    assert set(SEEDS) == set(hostile_seeds)
    case = hostile.draw_case(hostile_seeds, hostile.Picker.from_hypothesis(data), seed_name)
    shown = (case.content or b"")[:120]
    note(f"seed {seed_name}, target {case.label} ({case.target}), --out {case.out}: {shown!r}")
    result = hostile.run_case(cli_server, case, tmp_path_factory.mktemp("fuzz"))
    note(f"exit {result.outcome.code}: {result.outcome.stderr[-500:]!r}")
    assert not result.problems, result.problems
