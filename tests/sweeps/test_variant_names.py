"""Named variants: ``NAME=SET`` told from a bare set, ``{name, set}`` tables, duplicate names
refused in one line, the base named by its scheme, the names in the results' ``variant_name``
column and the summary — and a sweep folder written before the column still reads."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from hypothesis import given
from hypothesis import strategies as st
from typer.testing import CliRunner

import omniservo
from omniservo.cli import app
from omniservo.errors import ScenarioError
from omniservo.sweeps.dataset import RESULTS, write_chunk
from omniservo.sweeps.ledger import rewrite
from omniservo.sweeps.plan import make_plan, parse_variant
from omniservo.sweeps.report import shares
from omniservo.sweeps.state import read_state
from omniservo.sweeps.summary import Results
from omniservo.sweeps.taxonomy import CLASSES

SCENARIO = "ibvs-perspective"
SMALL = ["sweep.trials=6", "sweep.chunk=3", "sweep.rotation_deg=[0, 20]", "simulation.iterations=200"]


@pytest.mark.parametrize(
    ("text", "name", "sets"),
    [
        ('homography=scheme="homography"', "homography", 'scheme="homography"'),
        ("fast=control.gain=2", "fast", "control.gain=2"),
        ("two-gains=control.gain=2,simulation.dt=0.02", "two-gains", "control.gain=2,simulation.dt=0.02"),
        ('rig=camera={model="rig",cameras=[{x=1}]}', "rig", 'camera={model="rig",cameras=[{x=1}]}'),
        ("points=camera.cameras[0].xi=0.5", "points", "camera.cameras[0].xi=0.5"),
        ("plain=", "plain", ""),
        ('scheme="homography"', None, 'scheme="homography"'),  # a top-level key: a bare set
        ("control.gain=2", None, "control.gain=2"),
        ("scheme=homography", None, "scheme=homography"),  # a value, not key=
        ('description="a=b"', None, 'description="a=b"'),
        ("", None, ""),
    ],
)
def test_name_or_bare_set(text: str, name: str | None, sets: str) -> None:
    assert parse_variant(text) == (name, sets)


# Built and validated at import: validating a regex strategy first imports (and pytest then
# compiles) hypothesis's regex module, and CPython 3.11.7 can fail that compile deep inside a
# running test with "SystemError: AST constructor recursion depth mismatch" (fixed in 3.11.8).
NAMES = st.from_regex(r"[a-z][a-z0-9_-]{0,10}", fullmatch=True)
KEYS = st.from_regex(r"[a-z]{1,8}(\.[a-z_]{1,8}){0,2}", fullmatch=True)
NAMES.validate()
KEYS.validate()


@given(
    NAMES,
    KEYS,
    st.sampled_from(["2", '"x=y"', "[1, 2]", "{a=1}", "true", "0.5"]),
)
def test_name_round_trip(name: str, key: str, value: str) -> None:
    """``NAME=key=value`` gives back the name and the set; ``key=value`` alone is a bare set
    whatever the key (dotted or top-level) and the TOML value."""
    sets = f"{key}={value}"
    assert parse_variant(f"{name}={sets}") == (name, sets)
    assert parse_variant(sets) == (None, sets)


def test_names_in_the_plan_and_the_base_named_by_its_scheme() -> None:
    plan = make_plan(SCENARIO, SMALL, ["", "fast=control.gain=1.5", "control.gain=0.8"])
    assert [v.name for v in plan.variants] == ["ibvs-points (base)", "fast", "control.gain=0.8"]
    assert [v.label for v in plan.variants] == ["base", "control.gain=1.5", "control.gain=0.8"]


@pytest.mark.parametrize(
    ("variants", "message"),
    [
        (
            ["a=control.gain=1.5", "a=control.gain=2"],
            r"^--variant 'a=control.gain=2': the name 'a' is given to two",
        ),
        (["1a=control.gain=2"], None),  # not a name: a bare set with key 1a, refused as a set
        (["a.b=control.gain=2"], None),
    ],
)
def test_cli_names_refused(variants: list[str], message: str | None) -> None:
    with pytest.raises(ScenarioError) as err:
        make_plan(SCENARIO, SMALL, variants)
    assert "\n" not in str(err.value)
    if message is not None:
        assert err.match(message)


def test_table_variants_named_and_duplicates_refused(tmp_path: Path) -> None:
    toml = tmp_path / "study.toml"
    body = (Path(omniservo.__file__).parent / "scenarios" / "builtin" / f"{SCENARIO}.toml").read_text()
    table = (
        "\n[sweep]\ntrials = 4\nrotation_deg = [0, 10]\n"
        'variants = ["", {name = "fast", set = "control.gain=1.5"}, "control.gain=0.8"]\n'
    )
    toml.write_text(body + table, encoding="utf-8")
    plan = make_plan(str(toml))
    assert [v.name for v in plan.variants] == ["ibvs-points (base)", "fast", "control.gain=0.8"]
    toml.write_text(
        body + table.replace('"control.gain=0.8"', '{name = "fast", set = "control.gain=2"}'),
        encoding="utf-8",
    )
    with pytest.raises(ScenarioError) as err:
        make_plan(str(toml))
    text = str(err.value)
    assert "\n" not in text and "study.toml" in text and "sweep" in text and "'fast'" in text
    toml.write_text(body + table.replace('name = "fast"', 'name = "has space"'), encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"study\.toml.*sweep\.variants.*has space"):
        make_plan(str(toml))
    result = CliRunner().invoke(app, ["sweep", str(toml), "--out", str(tmp_path / "o"), "--workers", "0"])
    assert result.exit_code == 2 and "has space" in result.output


def test_names_in_the_results_and_an_old_folder_reads(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    table = omniservo.sweep(SCENARIO, out, overrides=SMALL, variants=["", "fast=control.gain=1.5"], workers=0)
    assert table.column_names[:3] == ["variant", "variant_name", "trial"]
    assert table.column("variant_name").to_pylist() == ["ibvs-points (base)"] * 6 + ["fast"] * 6
    assert [r["variant"] for r in shares(out)] == ["ibvs-points (base)", "fast"]
    # an older folder: chunks without the column, its sweep.json without names (unnamed
    # variants, so the fingerprint is unchanged); the names follow from the labels
    state = json.loads((out / "sweep.json").read_text())
    if "name" in state["variants"][1]:  # an explicit name is part of the description
        out2 = tmp_path / "old"
        omniservo.sweep(SCENARIO, out2, overrides=SMALL, variants=["", "control.gain=1.5"], workers=0)
        out = out2
    recorded = read_state(out)
    assert recorded is not None
    records = {}
    for c in range(recorded.chunks):
        path = out / RESULTS / f"chunk-{c:06d}.parquet"
        old = pq.read_table(path).drop_columns(["variant_name", "window_error_first"])
        records[c] = write_chunk(out, c, old, recorded.fingerprint)
    rewrite(out, recorded.fingerprint, records)
    back = omniservo.load_sweep(out)
    assert back.column("variant_name").to_pylist() == ["ibvs-points (base)"] * 6 + ["control.gain=1.5"] * 6
    assert "window_error_first" not in back.column_names
    res = Results.from_table(back, recorded.labels, recorded.names)
    assert [res.name(label) for label in res.labels] == ["ibvs-points (base)", "control.gain=1.5"]
    assert res.classes is not None and set(res.classes) <= set(CLASSES)
    result = CliRunner().invoke(app, ["atlas", str(out), "--out", str(tmp_path / "atlas")])
    assert result.exit_code == 0, result.output
    assert "ibvs-points (base)" in (tmp_path / "atlas" / "atlas.html").read_text(encoding="utf-8")
