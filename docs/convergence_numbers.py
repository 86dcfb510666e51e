"""The numbers of docs/convergence.md, from the folders of the built-in convergence studies.

Every table and every number quoted in the page's text lies between a pair of markers,
``<!-- convergence_numbers NAME: begin -->`` … ``<!-- convergence_numbers NAME: end -->``;
this script computes each block from the sweep folder of its study (``RUNS/STUDY``, written
by ``omniservo sweep STUDY --out RUNS/STUDY``) and rewrites it in every ``--page``::

    python docs/convergence_numbers.py --runs RUNS --page docs/convergence.md --page README.md

A block is named ``STUDY`` (the study's summary table) or ``STUDY/PART`` (one of the
analyses below). A page's block whose study folder is missing is an error, unless
``--skip-missing``, which leaves it as it is. Shares come with 95 % Wilson score intervals
(:func:`omniservo.sweeps.stats.wilson`); failure classes are those of the atlas
(:func:`omniservo.sweeps.taxonomy.classify`).
"""

from __future__ import annotations

import argparse
import itertools
import re
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from omniservo.atomic import atomic_write_text
from omniservo.errors import OmniservoError
from omniservo.sweeps.api import load_sweep
from omniservo.sweeps.stats import wilson
from omniservo.sweeps.summary import Results
from omniservo.sweeps.taxonomy import FAILURES, POSE_TOLERANCE_DEG, POSE_TOLERANCE_M

BLOCK = re.compile(
    r"(<!-- convergence_numbers (?P<name>[\w./-]+): begin -->\n)(?P<body>.*?)"
    r"(<!-- convergence_numbers (?P=name): end -->)",
    re.S,
)
"""A block of a page: its begin marker, its text and its end marker."""


ROTATION_BINS = (0.0, 90.0, 135.0, 160.0, 170.0, 180.0)
"""Initial rotation bins (degrees) of the per-angle tables."""


@dataclass
class Study:
    """One sweep folder's trials, by variant name in the sweep's order."""

    name: str
    names: list[str]
    res: Results
    final_t_mm: NDArray[np.float64]
    final_r_deg: NDArray[np.float64]
    trial: NDArray[np.int64]

    def rows(self, name: str) -> NDArray[np.bool_]:
        """The rows ``(R,)`` of variant ``name``."""
        label = next(lab for lab in self.res.labels if self.res.name(lab) == name)
        return np.asarray(self.res.variant == label)

    def classes(self) -> NDArray[np.str_]:
        """Each trial's failure class ``(R,)`` (its stop reason where unclassified)."""
        return self.res.classes if self.res.classes is not None else self.res.stop_reason


def _results(folder: Path) -> tuple[Any, Results, dict[str, Any]]:
    """The Arrow table, the atlas's :class:`Results` and the recorded state of ``folder``."""
    from omniservo.sweeps.atlas import load_results

    res, described = load_results(folder)
    return load_sweep(folder), res, described


def atlas(folder: Path, out: Path) -> list[Path]:
    """Write the atlas of the sweep in ``folder`` into ``out`` (as ``omniservo atlas``) and
    return the files written."""
    from omniservo.sweeps.atlas import write_atlas

    _, res, described = _results(folder)
    out.mkdir(parents=True, exist_ok=True)
    return write_atlas(out, res, described)[1]


def load(folder: Path) -> Study:
    """The study in ``folder`` (a finished sweep); :class:`OmniservoError` if it is not one."""
    table, res, described = _results(folder)

    def col(c: str) -> np.ndarray:
        return np.asarray(table.column(c).to_numpy(zero_copy_only=False))

    return Study(
        str(described["name"]),
        [res.name(lab) for lab in res.labels],
        res,
        1000.0 * col("final_translation_error_m").astype(float),
        col("final_rotation_error_deg").astype(float),
        col("trial").astype(np.int64),
    )


def pct(x: float) -> str:
    """``x`` (a share in 0–1) in percent with two decimals, or with as many more (up to four)
    as it takes not to print a share below 100 % as 100.00 or one above 0 as 0.00 (rounding
    errors of 1e-12 are not a difference: the Wilson bound at k = n is 1)."""
    x = round(float(x), 12)
    text = ""
    for digits in (2, 3, 4):
        text = f"{100 * x:.{digits}f}"
        if (float(text) < 100.0 or x >= 1.0) and (float(text) > 0.0 or x <= 0.0):
            return text
    return text


def share(k: int, n: int) -> str:
    """``k / n``, the share and its 95 % Wilson interval, in percent."""
    if n == 0:
        return "0 / 0 | – | –"
    low, high = wilson(k, n)
    return f"{k:,} / {n:,} | {pct(k / n)} % | {pct(float(low))}–{pct(float(high))} %"


def failure_text(classes: NDArray[np.str_]) -> str:
    """The failure classes that occur, with their counts (``none`` when every trial succeeded)."""
    parts = [f"{int(np.sum(classes == c)):,} `{c}`" for c in FAILURES if np.any(classes == c)]
    return ", ".join(parts) if parts else "none"


def summary(study: Study) -> str:
    """Per variant: trials, converged count, share and interval, median iterations of the
    converged trials, the failure classes."""
    lines = [
        "| variant | converged / trials | share | 95 % interval | median iterations | failures |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    classes = study.classes()
    for name in study.names:
        m = study.rows(name)
        ok = study.res.converged[m]
        its = study.res.iterations[m][ok]
        med = f"{np.median(its):.0f}" if its.size else "–"
        lines.append(
            f"| {name} | {share(int(ok.sum()), int(m.sum()))} | {med} | {failure_text(classes[m])} |"
        )
    return "\n".join(lines) + "\n"


def onset(study: Study) -> str:
    """Per variant: the smallest initial rotation of a failed trial (its distance and class),
    and the failures below and from 150°."""
    lines = [
        "| variant | smallest failing rotation | at distance | its class "
        "| failures < 150° | failures ≥ 150° |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    classes = study.classes()
    for name in study.names:
        m = study.rows(name) & ~study.res.converged
        if not np.any(m):
            lines.append(f"| {name} | no failure | – | – | 0 | 0 |")
            continue
        rot = study.res.rotation_deg[m]
        i = int(np.argmin(rot))
        below = int(np.sum(rot < 150.0))
        lines.append(
            f"| {name} | {rot[i]:.1f}° | {study.res.translation_m[m][i]:.2f} m | `{classes[m][i]}` "
            f"| {below:,} | {rot.size - below:,} |"
        )
    return "\n".join(lines) + "\n"


def _binned(study: Study, values: NDArray[np.float64], edges: Sequence[float], unit: str) -> str:
    """Converged share per variant (rows) in each bin of ``values`` (columns)."""
    heads = [f"{a:g}–{b:g}{unit}" for a, b in itertools.pairwise(edges)]
    lines = ["| variant | " + " | ".join(heads) + " |", "| --- |" + " --- |" * len(heads)]
    for name in study.names:
        m = study.rows(name)
        cells = []
        for j, (a, b) in enumerate(itertools.pairwise(edges)):
            last = j == len(heads) - 1
            inside = m & (values >= a) & ((values <= b) if last else (values < b))
            n, k = int(inside.sum()), int((inside & study.res.converged).sum())
            if n == 0:
                cells.append("–")
                continue
            low, high = wilson(k, n)
            cells.append(f"{pct(k / n)} % ({pct(float(low))}–{pct(float(high))}), n = {n:,}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def by_rotation(study: Study) -> str:
    """Converged share per variant and initial-rotation bin (:data:`ROTATION_BINS`)."""
    return _binned(study, study.res.rotation_deg, ROTATION_BINS, "°")


def by_distance(study: Study) -> str:
    """Converged share per variant in three equal bins of the sampled initial distance, over
    the rotations below 160° and over those from 160° (where failures concentrate)."""
    t = study.res.translation_m
    edges = list(np.round(np.linspace(0.0, float(np.max(t)) if t.size else 1.0, 4), 2))
    edges[-1] = max(edges[-1], float(np.max(t)) if t.size else 1.0)
    out = []
    for title, keep in (
        ("rotation < 160°", study.res.rotation_deg < 160.0),
        ("rotation ≥ 160°", study.res.rotation_deg >= 160.0),
    ):
        sub = Study(
            study.name,
            study.names,
            _subset(study.res, keep),
            study.final_t_mm[keep],
            study.final_r_deg[keep],
            study.trial[keep],
        )
        out.append(f"*{title}:*\n\n" + _binned(sub, sub.res.translation_m, edges, " m"))
    return "\n".join(out)


def _subset(res: Results, keep: NDArray[np.bool_]) -> Results:
    """The rows ``keep`` of ``res``."""
    return Results(
        res.labels,
        res.variant[keep],
        res.translation_m[keep],
        res.rotation_deg[keep],
        res.converged[keep],
        res.stop_reason[keep],
        res.iterations[keep],
        res.rejected[keep],
        res.names,
        None if res.classes is None else res.classes[keep],
    )


def paired(study: Study, a: str, b: str, from_deg: float = 150.0) -> str:
    """Variants ``a`` and ``b`` from the same poses of at least ``from_deg`` of rotation: each
    one's converged share, and the poses where exactly one converged (McNemar's discordant
    pairs), with the share of them won by ``a`` and its Wilson interval."""
    ma, mb = study.rows(a), study.rows(b)
    big_a = study.res.rotation_deg[ma] >= from_deg
    ta, tb = study.trial[ma][big_a], study.trial[mb][study.res.rotation_deg[mb] >= from_deg]
    if not np.array_equal(np.sort(ta), np.sort(tb)):
        raise OmniservoError(f"{study.name}: {a} and {b} do not share their initial poses")
    ca = dict(zip(ta.tolist(), study.res.converged[ma][big_a].tolist(), strict=True))
    cb = dict(
        zip(
            tb.tolist(), study.res.converged[mb][study.res.rotation_deg[mb] >= from_deg].tolist(), strict=True
        )
    )
    n = len(ca)
    ka, kb = sum(ca.values()), sum(cb.values())
    only_a = sum(1 for t in ca if ca[t] and not cb[t])
    only_b = sum(1 for t in ca if cb[t] and not ca[t])
    lines = [
        f"| from {from_deg:g}° of rotation | converged / trials | share | 95 % interval |",
        "| --- | --- | --- | --- |",
        f"| {a} | {share(ka, n)} |",
        f"| {b} | {share(kb, n)} |",
    ]
    d = only_a + only_b
    text = "\n".join(lines) + "\n\n"
    text += f"Difference: {100 * (ka - kb) / max(n, 1):+.2f} percentage points ({a} − {b}). "
    if d:
        low, high = wilson(only_a, d)
        text += (
            f"Of the {d:,} poses where exactly one of the two converged, {a} converged in "
            f"{only_a:,} ({100 * only_a / d:.1f} %, 95 % interval {100 * float(low):.1f}–"
            f"{100 * float(high):.1f} %) and {b} in {only_b:,}.\n"
        )
    else:
        text += "No pose where exactly one of the two converged.\n"
    return text


def settled(study: Study) -> NDArray[np.bool_]:
    """The trials ``(R,)`` that converged, or ran to the last iteration and ended within the
    atlas's pose tolerances of the goal (1 cm and 1°): the success of a run under noise, which
    never reaches ``stop_error`` and whose ‖e‖ does not decrease steadily near its end."""
    near = (study.final_t_mm <= 1000.0 * POSE_TOLERANCE_M) & (study.final_r_deg <= POSE_TOLERANCE_DEG)
    return np.asarray(study.res.converged | ((study.res.stop_reason == "max_iterations") & near))


def noise(study: Study) -> str:
    """Per variant: the settled share (:func:`settled`) with its interval, and the final pose
    error of all its trials that ran (did not stop on a lost feature or a degeneracy):
    median, 95th percentile and largest, in mm and degrees; the failures' classes."""
    lines = [
        "| variant | settled / trials | share | 95 % interval | final translation error (mm): median, "
        "p95, max | final rotation error (°): median, p95, max | not settled |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    classes = study.classes()
    for name in study.names:
        m = study.rows(name)
        ok = m & settled(study)
        ran = m & np.isin(study.res.stop_reason, ("converged", "max_iterations"))

        def stats(v: NDArray[np.float64]) -> str:
            if not v.size:
                return "–"
            p50, p95 = np.percentile(v, [50, 95])
            return f"{p50:.3g}, {p95:.3g}, {np.max(v):.3g}"

        lines.append(
            f"| {name} | {share(int(ok.sum()), int(m.sum()))} | {stats(study.final_t_mm[ran])} "
            f"| {stats(study.final_r_deg[ran])} | {failure_text(classes[m & ~ok])} |"
        )
    return "\n".join(lines) + "\n"


def headline(study: Study) -> str:
    """One line for the README: each variant's converged share, interval and trial count."""
    parts = []
    for name in study.names:
        m = study.rows(name)
        k, n = int(study.res.converged[m].sum()), int(m.sum())
        low, high = wilson(k, n)
        parts.append(f"{name} {k:,} / {n:,} ({pct(float(low))}–{pct(float(high))} %)")
    return ", ".join(parts) + "\n"


PARTS: dict[str, Callable[[Study], str]] = {
    "summary": summary,
    "onset": onset,
    "rotation": by_rotation,
    "distance": by_distance,
    "tahri": lambda s: paired(s, "invariants", "image-points"),
    "noise": noise,
    "headline": headline,
}
"""The analyses a block ``STUDY/PART`` can ask for (``STUDY`` alone: ``summary``)."""


def rewrite(page: str, runs: Path, skip_missing: bool = False, cache: dict[str, Study] | None = None) -> str:
    """``page`` with every block recomputed from the study folders under ``runs``."""
    cache = {} if cache is None else cache

    def block(m: re.Match[str]) -> str:
        name = m.group("name")
        study_name, _, part = name.partition("/")
        part = part or "summary"
        if part not in PARTS:
            raise OmniservoError(
                f"block {name!r}: unknown part {part!r} (expected one of {', '.join(PARTS)})"
            )
        folder = runs / study_name
        if not (folder / "sweep.json").is_file():
            if skip_missing:
                return m.group(0)
            raise OmniservoError(
                f"block {name!r}: {folder} holds no sweep (run omniservo sweep {study_name} --out {folder})"
            )
        if study_name not in cache:
            cache[study_name] = load(folder)
        return m.group(1) + PARTS[part](cache[study_name]) + m.group(4)

    return BLOCK.sub(block, page)


def main(argv: Sequence[str] | None = None) -> int:
    """Rewrite the blocks of every ``--page`` in place (atomically)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, required=True, help="folder holding one sweep folder per study")
    parser.add_argument(
        "--page", type=Path, action="append", required=True, help="a page to rewrite (repeatable)"
    )
    parser.add_argument("--atlas", type=Path, help="also write each study's atlas into ATLAS/STUDY")
    parser.add_argument(
        "--skip-missing", action="store_true", help="leave the blocks of missing studies as they are"
    )
    args = parser.parse_args(argv)
    cache: dict[str, Study] = {}
    try:
        if args.atlas is not None:
            for folder in sorted(p for p in args.runs.iterdir() if (p / "sweep.json").is_file()):
                atlas(folder, args.atlas / folder.name)
        for page in args.page:
            text = page.read_text(encoding="utf-8")
            new = rewrite(text, args.runs, args.skip_missing, cache)
            if new != text:
                atomic_write_text(page, new)
            print(f"{page}: {len(BLOCK.findall(text))} blocks")
    except (OmniservoError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
