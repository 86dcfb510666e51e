"""The full record of a batch run (``record="full"``): each trial's poses, twists, ‖e‖ and,
optionally, error components per iteration."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from omniservo.geometry import matrix_to_pose

Array = NDArray[np.float64]


class Records:
    """Time-major records ``(capacity, B, …)`` — iteration k of every trial is one block, so the
    loop writes contiguous memory — grown by doubling, so memory follows the iterations
    actually run rather than the limit. The results are trial-major views of them; entries a
    trial did not reach are set to NaN once, at the end."""

    def __init__(self, B: int, K: int) -> None:
        self.B, self.K = B, K
        self.size = 0
        self.arrays: dict[str, Array] = {}

    def _grow(self, k: int, shapes: dict[str, tuple[int, ...]]) -> None:
        new = min(self.K, max(2 * self.size, 64, k + 1))
        for name, tail in shapes.items():
            grown = np.empty((new, self.B) + tail)
            old = self.arrays.get(name)
            if old is not None:
                grown[: self.size] = old[: self.size]
            self.arrays[name] = grown
        self.size = new

    def ensure(self, k: int, width: int | None) -> None:
        """Room for iteration ``k`` (and error components ``width`` wide, unless None)."""
        if k >= self.size or (width is not None and "errors" not in self.arrays):
            shapes = {"poses": (6,), "twists": (6,), "err": ()}
            if width is not None:
                shapes["errors"] = (width,)
            self._grow(k, shapes)

    def write(
        self, k: int, rows: NDArray[np.int64], T: Array, twist: Array, en: Array, error: Array | None
    ) -> None:
        self.ensure(k, None if error is None else error.shape[-1])
        a = self.arrays
        a["poses"][k, rows] = matrix_to_pose(T)
        a["twists"][k, rows] = twist
        a["err"][k, rows] = en
        if error is not None:
            a["errors"][k, rows] = error

    def trial_major(self, iters: NDArray[np.int64]) -> tuple[Array, Array, Array, Array | None]:
        """``(B, kmax, …)`` poses, twists, ‖e‖ and error components (or None), NaN past each
        trial's last iteration."""
        kmax = int(iters.max()) if self.B else 0
        unreached = np.arange(kmax)[None, :] >= iters[:, None]
        out = {}
        for name in ("poses", "twists", "err", "errors"):
            a = self.arrays.get(name)
            if a is None:
                if name == "errors":
                    continue
                a = np.empty((0, self.B) + ((6,) if name != "err" else ()))
            a = np.swapaxes(a[:kmax], 0, 1)
            a[unreached[:, : a.shape[1]]] = np.nan
            out[name] = a
        return out["poses"], out["twists"], out["err"], out.get("errors")
