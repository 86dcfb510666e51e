"""``atlas.html``: a sweep's atlas as one self-contained page — the summary table (per variant the
trials, converged share with its 95 % Wilson interval, median iterations and failure classes),
the study's settings and every figure embedded as a base64 PNG. No script, no external
resource: the file opens offline and can be mailed as it is.
"""

from __future__ import annotations

import base64
import html
import json
from typing import Any

from omniservo.sweeps.atlas_failures import CLASS_TEXT
from omniservo.sweeps.taxonomy import (
    FAILURES,
    POSE_TOLERANCE_DEG,
    POSE_TOLERANCE_M,
    RETREAT_RATIO,
    STALL_DECREASE,
)

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; padding: 0 1em; max-width: 75em; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 2em; }
table { border-collapse: collapse; font-size: 0.9em; margin: 0.5em 0; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; white-space: nowrap; }
th { background: #f2f2f2; white-space: normal; } td.name, th.name { text-align: left; }
td.set { text-align: left; font-family: monospace; font-size: 0.85em; white-space: normal;
  word-break: break-all; }
figure { margin: 1.5em 0; } figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { font-size: 0.9em; color: #444; } dl { display: grid; grid-template-columns: max-content auto; }
dt { font-weight: 600; padding-right: 1em; } dd { margin: 0; font-family: monospace; }
"""


def _e(value: object) -> str:
    """``value`` as escaped HTML text."""
    return html.escape(str(value), quote=True)


def _percent(value: object) -> str:
    """A share as a percentage (``–`` when not a number)."""
    try:
        return f"{100.0 * float(value):.1f} %"  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return "–"


def summary_table(rows: list[dict[str, object]]) -> str:
    """The summary rows (:func:`omniservo.sweeps.summary.summary_rows`) as an HTML table, one
    ``<tr class="variant">`` per variant."""
    failures = [c for c in FAILURES if any(row.get(f"class_{c}") for row in rows)]
    head = ["variant", "trials", "converged", "share", "95 % Wilson interval", "median iterations"]
    cells = "".join(f"<th{' class=name' if h == 'variant' else ''}>{_e(h)}</th>" for h in head)
    cells += "".join(f"<th>{_e(CLASS_TEXT[c])}</th>" for c in failures) + "<th class=name>sets</th>"
    out = [f"<table id=summary><thead><tr>{cells}</tr></thead><tbody>"]
    for row in rows:
        median = row["median_iterations_converged"]
        med = f"{float(median):.0f}" if median == median else "–"  # type: ignore[arg-type]
        tds = [
            f"<td class=name>{_e(row['variant'])}</td>",
            f"<td>{_e(row['trials'])}</td>",
            f"<td>{_e(row['converged'])}</td>",
            f"<td>{_percent(row['converged_share'])}</td>",
            f"<td>{_percent(row['ci95_low'])} – {_percent(row['ci95_high'])}</td>",
            f"<td>{med}</td>",
            *(f"<td>{_e(row.get(f'class_{c}', 0))}</td>" for c in failures),
            f"<td class=set>{_e(row.get('overrides', ''))}</td>",
        ]
        out.append(f"<tr class=variant>{''.join(tds)}</tr>")
    out.append("</tbody></table>")
    return "\n".join(out)


def _settings(state: dict[str, Any]) -> str:
    """The study's settings as a definition list: its scenario, the ``[sweep]`` table, the
    simulation and control tables, the trials and seed, the package version."""
    sc = state.get("scenario") or {}
    items: list[tuple[str, object]] = [
        ("scenario", sc.get("name", state.get("name", ""))),
        ("description", sc.get("description", "")),
        ("trials", state.get("trials", "")),
        ("chunk", state.get("chunk", "")),
        ("seed", state.get("seed", "")),
        ("complete", state.get("complete", "")),
        ("omniservo", state.get("version", "")),
        ("scheme", sc.get("scheme", "")),
        ("camera", sc.get("camera", "")),
        ("target", sc.get("target", "")),
        ("desired", sc.get("desired", "")),
        ("control", sc.get("control", "")),
        ("simulation", sc.get("simulation", "")),
        ("sweep", {k: v for k, v in (sc.get("sweep") or {}).items() if k != "variants"}),
    ]

    def text(v: object) -> str:
        if isinstance(v, (dict, list)):
            return json.dumps({k: x for k, x in v.items() if x is not None} if isinstance(v, dict) else v,
                              ensure_ascii=False)  # fmt: skip
        return str(v)

    body = "".join(f"<dt>{_e(k)}</dt><dd>{_e(text(v))}</dd>" for k, v in items if v not in ("", None, {}))
    return f"<dl id=settings>{body}</dl>"


def _taxonomy() -> str:
    """The failure classes' definitions, with the thresholds in force."""
    return (
        "<ul id=taxonomy>"
        "<li><b>features lost</b>, <b>degenerate</b>, <b>diverged</b>, <b>joint limit</b>: the loop's "
        "own stop reason.</li>"
        "<li>For a trial that ran out of iterations, in this order: <b>retreated</b> — it ended farther "
        f"from the desired pose than {RETREAT_RATIO:g} × (its initial distance + its closest range to "
        "the target); <b>near the goal</b> — it ended within "
        f"{POSE_TOLERANCE_M:g} m and {POSE_TOLERANCE_DEG:g}° of the desired pose; farther than that, "
        f"<b>still decreasing</b> — ‖e‖ fell by at least {100 * STALL_DECREASE:g} % over the last "
        "window of iterations; <b>stalled (local minimum)</b> — it did not.</li></ul>"
    )


def atlas_html(
    state: dict[str, Any], rows: list[dict[str, object]], figures: list[tuple[str, str, bytes]]
) -> str:
    """The page: a title from the recorded ``state`` (``sweep.json``), the summary ``rows``, the
    failure classes' definitions, each of ``figures`` (``name``, caption, PNG bytes) as an
    ``<img>`` of a ``data:image/png;base64`` URI, and the settings."""
    name = str(state.get("name", "sweep"))
    trials = state.get("trials", "")
    variants = len(rows)
    figs = "\n".join(
        f'<figure id="{_e(fname)}"><img alt="{_e(caption)}" '
        f'src="data:image/png;base64,{base64.b64encode(png).decode("ascii")}">'
        f"<figcaption>{_e(caption)}</figcaption></figure>"
        for fname, caption, png in figures
    )
    partial = (
        "" if state.get("complete", True) else "<p><b>Unfinished sweep</b>: the finished chunks only.</p>"
    )
    return (
        "<!DOCTYPE html>\n<html lang=en><head><meta charset=utf-8>"
        f"<title>{_e(name)}: convergence atlas</title>"
        '<meta name=viewport content="width=device-width, initial-scale=1">'
        f"<style>{_STYLE}</style></head><body>\n"
        f"<h1>{_e(name)}: convergence atlas</h1>\n"
        f"<p>{_e(trials)} initial poses × {variants} variants, every variant from the same poses."
        f"</p>{partial}\n"
        f"<h2>Summary</h2>\n{summary_table(rows)}\n<h2>Failure classes</h2>\n{_taxonomy()}\n"
        f"<h2>Figures</h2>\n{figs}\n<h2>Settings</h2>\n{_settings(state)}\n</body></html>\n"
    )
