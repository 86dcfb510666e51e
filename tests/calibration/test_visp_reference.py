"""omniservo's hand-eye solution against ViSP's ``vpHandEyeCalibration::calibrate`` on the
committed noise-free motions of tests/data/visp_hand_eye (motions.txt, hand_eye.json; rebuilt
by its build.sh where ViSP is installed — the tests only read the files)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from omniservo.calibration import METHODS, calibrate_hand_eye
from omniservo.calibration.motions import EYE_IN_HAND_EMC, EYE_TO_HAND_BMC

DATA = Path(__file__).resolve().parents[1] / "data" / "visp_hand_eye"


def motion_sets() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``mode → (cMo, bMe)`` of motions.txt."""
    lines = (DATA / "motions.txt").read_text().splitlines()
    sets, k = {}, 0
    while k < len(lines):
        mode, n = lines[k].split()
        rows = np.array([[float(v) for v in line.split()] for line in lines[k + 1 : k + 1 + int(n)]])
        sets[mode] = (rows[:, :16].reshape(-1, 4, 4), rows[:, 16:].reshape(-1, 4, 4))
        k += 1 + int(n)
    return sets


def visp() -> dict[str, np.ndarray]:
    cases = json.loads((DATA / "hand_eye.json").read_text())["cases"]
    assert all(c["status"] == 0 for c in cases)
    return {c["mode"]: np.array(c["X"]) for c in cases}


@pytest.mark.parametrize("mode", ["eye_in_hand", "eye_to_hand"])
@pytest.mark.parametrize("method", METHODS)
def test_the_solution_is_that_of_visp(mode: str, method: str) -> None:
    cMo, bMe = motion_sets()[mode]
    assert cMo.shape == (15, 4, 4)
    r = calibrate_hand_eye(bMe, cMo, mode=mode, method=method)  # type: ignore[arg-type]
    np.testing.assert_allclose(r.X, visp()[mode], atol=1e-6, rtol=0)


def test_the_solution_of_visp_is_the_simulated_truth() -> None:
    ref = visp()
    np.testing.assert_allclose(ref["eye_in_hand"], EYE_IN_HAND_EMC, atol=1e-9)
    np.testing.assert_allclose(ref["eye_to_hand"], EYE_TO_HAND_BMC, atol=1e-9)
