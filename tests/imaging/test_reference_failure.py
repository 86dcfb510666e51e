"""A run from images whose reference misses part of the pattern leaves what to inspect.

Truth: the tag grid of benhimane-parabolic-images shrunk to 6 cm tags (about 9-10 px a side
in the image at the desired pose, under the ~12 px the detector needs), whose true corners
are the camera model's projection of the pattern at the desired pose.
"""

from __future__ import annotations

import csv
import re
from pathlib import Path

import cv2
import numpy as np
from typer.testing import CliRunner

from omniservo.cli import app
from omniservo.imaging.reference_check import index_ranges, size_note
from omniservo.scenarios.build import build_camera, build_pattern, desired_matrix
from omniservo.scenarios.loader import load_scenario

SMALL_TAGS = ["target.pattern.tag_size=0.06", "target.pattern.spacing=0.05", "simulation.iterations=5"]


def test_a_failed_reference_keeps_the_image_its_detections_and_says_the_tag_size(tmp_path: Path) -> None:
    sc = load_scenario("benhimane-parabolic-images", SMALL_TAGS)
    camera, target = build_camera(sc.camera), build_pattern(sc.target.pattern)  # type: ignore[arg-type]
    truth = camera.project(target.corners_in(desired_matrix(sc)))  # (24, 2)
    quads = truth.reshape(-1, 4, 2)
    sides = np.linalg.norm(quads - np.roll(quads, 1, axis=1), axis=-1).mean(-1)
    assert 8.0 < sides.min() < sides.max() < 11.0  # the case: tags of about 10 px

    args = ["run", "benhimane-parabolic-images", "--out", str(tmp_path / "o"), "--no-plots"]
    res = CliRunner().invoke(app, args + [a for s in SMALL_TAGS for a in ("--set", s)])
    assert res.exit_code == 2, res.output
    (line,) = res.output.strip().splitlines()
    found = re.search(r"desired pose: (\d+)/24 of the pattern's points found in the reference image", line)
    assert found is not None and 0 < int(found[1]) < 24, line
    assert f"the tags appear {sides.min():.1f}-{sides.max():.1f} px wide" in line
    assert "the detector needs about 12 px" in line and "partial results kept in" in line

    partial = tmp_path / "o" / "partial"
    reference = cv2.imread(str(partial / "reference.png"), cv2.IMREAD_GRAYSCALE)
    assert reference is not None and reference.shape == (800, 800)
    annotated = cv2.imread(str(partial / "reference_detections.png"))
    assert annotated is not None and annotated.shape == (800, 800, 3)
    rows = list(csv.DictReader((partial / "reference_detections.csv").open()))
    assert [int(r["point"]) for r in rows] == list(range(24))
    true_csv = np.array([[float(r["u_true"]), float(r["v_true"])] for r in rows])
    np.testing.assert_allclose(true_csv, truth, atol=1e-9)
    seen = [r for r in rows if r["found"] == "1"]
    assert len(seen) == int(found[1]) and all(r["u"] == r["v"] == "" for r in rows if r["found"] == "0")
    measured = np.array([[float(r["u"]), float(r["v"])] for r in seen])
    expected = truth[[int(r["point"]) for r in seen]]
    assert np.abs(measured - expected).max() < 1.5  # the detections are of the right corners
    missing = index_ranges([int(r["point"]) for r in rows if r["found"] == "0"])
    assert f"(missing {missing})" in line


def test_size_note_and_index_ranges() -> None:
    sc = load_scenario("benhimane-parabolic-images")
    target = build_pattern(sc.target.pattern)  # type: ignore[arg-type]
    square = np.array([[0.0, 0.0], [20.0, 0.0], [20.0, 20.0], [0.0, 20.0]])
    pixels = np.concatenate([square + 40 * k for k in range(6)])
    assert size_note(target, pixels) == "the tags appear 20.0 px wide, the detector needs about 12 px"
    assert size_note(target, np.full((24, 2), np.nan)) == "the tags are out of the image at the desired pose"
    assert index_ranges([0, 1, 2, 5, 7, 8]) == "0-2, 5, 7-8" and index_ranges([]) == ""
