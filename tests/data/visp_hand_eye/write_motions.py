"""Writes motions.txt: the noise-free motions of the simulated Panda data sets that
hand_eye.cpp reads (run from the repository root with the source on PYTHONPATH).

Format: a line ``MODE N`` per set, then N lines of 32 numbers: the row-major 4 × 4 ``cMo``
then the row-major 4 × 4 ``bMe`` of each view (metres), 17 significant digits.
"""

from __future__ import annotations

from pathlib import Path

from omniservo.calibration.motions import simulate_hand_eye
from omniservo.cameras.unified import UnifiedCamera
from omniservo.imaging.targets import checkerboard


def main() -> None:
    """Write motions.txt next to this file."""
    camera = UnifiedCamera.fisheye(600.0, 600.0, 320.0, 240.0, 1.2, width=640, height=480)
    board = checkerboard(6, 9, 0.03)
    lines = []
    for mode in ("eye_in_hand", "eye_to_hand"):
        ds = simulate_hand_eye(camera, board, mode=mode, n_views=15, images=False, noise_px=0.0, seed=11)
        lines.append(f"{mode} {ds.bMe.shape[0]}")
        for cMo, bMe in zip(ds.cMo_true, ds.bMe, strict=True):
            lines.append(" ".join(f"{v:.17g}" for v in (*cMo.ravel(), *bMe.ravel())))
    Path(__file__).with_name("motions.txt").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
