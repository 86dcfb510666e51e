"""Bad sweep input: each a one-line error naming the key (exit 2 from the command line)."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from omniservo.cli import app
from omniservo.errors import ScenarioError
from omniservo.sweeps.plan import make_plan, split_variant

BASE = ["sweep.trials=10", "sweep.rotation_deg=[0, 30]"]


@pytest.mark.parametrize(
    ("overrides", "variants", "message"),
    [
        (
            ["sweep.trials=0", "sweep.rotation_deg=[0, 30]"],
            None,
            r"sweep\.trials: input should be greater than 0",
        ),
        (
            ["sweep.trials=10", "sweep.rotation_deg=[30, 10]"],
            None,
            r"sweep\.rotation_deg: inverted range: min 30",
        ),
        (
            ["sweep.trials=10", "sweep.translation_m=[]"],
            None,
            r"sweep\.translation_m: expected a range \[min, max\]",
        ),
        (["sweep.trials=10", "sweep.translation_m=[0.5]"], None, r"sweep\.translation_m: expected a range"),
        (
            ["sweep.trials=10", "sweep.translation_m=[-1, 1]"],
            None,
            r"sweep\.translation_m\[0\]: input should be greater",
        ),
        (
            ["sweep.trials=10", "sweep.rotation_deg=[0, 200]"],
            None,
            r"sweep\.rotation_deg\[1\]: input should be less",
        ),
        (["sweep.trials=10"], None, r"sweep: give translation_m = \[min, max\]"),
        (["sweep.rotation_deg=[0, 10]"], None, r"sweep: trials is required"),
        (
            ["sweep.rotation_deg=[0, 10]", "sweep.grid={translation_m=[0.1], rotation_deg=[5], per_cell=2}"],
            None,
            r"sweep: give either a grid or translation_m/rotation_deg ranges",
        ),
        (
            ["sweep.trials=3", "sweep.grid={translation_m=[0.1], rotation_deg=[5], per_cell=2}"],
            None,
            r"sweep: trials = 3 but the grid holds 2 trials",
        ),
        (
            ["sweep.trials=10", "sweep.rotation_deg=[0, 30]", "sweep.chunk=0"],
            None,
            r"sweep\.chunk: input should be",
        ),
        (
            ["sweep.trials=10", "sweep.rotation_deg=[0, 30]", "sweep.colour=1"],
            None,
            r"sweep\.colour: unknown key",
        ),
        ([], None, r"sweep: the scenario has no \[sweep\] table"),
        (
            BASE,
            ["control.gain=-1"],
            r"--variant 'control.gain=-1': .*control\.gain: input should be greater than 0",
        ),
        (BASE, ["control.gian=1"], r"--variant 'control.gian=1': .*control\.gian: unknown key"),
        (BASE, ["sweep.seed=3"], r"--variant 'sweep.seed=3': sweep\.\* is shared by every variant"),
        (BASE, ["desired.t=[0, 0, -1]"], r"--variant 'desired.t=\[0, 0, -1\]': desired\.\* is shared"),
        (
            BASE,
            ["control.gain=1", "control.gain=1"],
            r"--variant 'control.gain=1': the same sets as the variant 'control.gain=1' \(given twice\)",
        ),
    ],
)
def test_bad_sweeps_are_one_line_errors(
    overrides: list[str], variants: list[str] | None, message: str
) -> None:
    with pytest.raises(ScenarioError, match=message) as exc:
        make_plan("ibvs-perspective", overrides, variants)
    assert "\n" not in str(exc.value)


def test_trials_and_chunk_options_replace_the_table() -> None:
    plan = make_plan("ibvs-perspective", BASE, None, trials=25, chunk=10)
    assert (plan.trials, plan.chunk, plan.chunks) == (25, 10, 3)
    assert [list(plan.trial_range(c)) for c in range(3)] == [
        list(range(10)),
        list(range(10, 20)),
        [20, 21, 22, 23, 24],
    ]
    with pytest.raises(ScenarioError, match=r"sweep\.trials: input should be greater than 0"):
        make_plan("ibvs-perspective", BASE, None, trials=0)


def test_variants_split_on_top_level_commas_only() -> None:
    assert split_variant('scheme="ibvs-sphere",control.gain=0.5') == (
        'scheme="ibvs-sphere"',
        "control.gain=0.5",
    )
    assert split_variant("a.b=[1, 2],c={d=1, e='x,y'}") == ("a.b=[1, 2]", "c={d=1, e='x,y'}")
    assert split_variant("") == ()


def test_the_plan_changes_its_fingerprint_with_anything_results_depend_on() -> None:
    a = make_plan("ibvs-perspective", BASE)
    assert make_plan("ibvs-perspective", BASE).fingerprint == a.fingerprint
    for changed in (
        make_plan("ibvs-perspective", [*BASE, "sweep.seed=1"]),
        make_plan("ibvs-perspective", [*BASE, "control.gain=0.6"]),
        make_plan("ibvs-perspective", BASE, ["control.gain=0.7"]),
        make_plan("ibvs-perspective", BASE, chunk=3),
    ):
        assert changed.fingerprint != a.fingerprint


def test_cli_bad_inputs_exit_2_with_one_line(tmp_path) -> None:
    runner = CliRunner()
    out = str(tmp_path / "a")
    cases = [
        ["sweep", "ibvs-perspective", "--out", out, "--trials", "0", "--set", "sweep.rotation_deg=[0,9]"],
        ["sweep", "ibvs-perspective", "--out", out, "--trials", "5", "--set", "sweep.rotation_deg=[9,0]"],
        ["sweep", "ibvs-perspective", "--out", str(tmp_path / "a"), "--set", "sweep.trials=5", "--set",
         "sweep.rotation_deg=[0,9]", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"],
        ["sweep", "ibvs-perspective", "--out", str(tmp_path / "a"), "--set", "sweep.trials=5", "--set",
         "sweep.rotation_deg=[0,9]", "--variant", "scheme='nope'"],
        ["sweep", "ibvs-perspective", "--out", out, "--set", "sweep.trials=5", "--set",
         "sweep.rotation_deg=[0,9]", "--scheduler", "nonsense"],
        ["sweep", "ibvs-perspective", "--out", out, "--set", "sweep.trials=5", "--set",
         "sweep.rotation_deg=[0,9]", "--scheduler", "udp://127.0.0.1:8786"],
        ["atlas", str(tmp_path / "none")],
    ]  # fmt: skip
    for args in cases:
        result = runner.invoke(app, args)
        assert result.exit_code == 2, (args, result.output)
        lines = [line for line in result.output.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith("error:"), result.output
    assert not (tmp_path / "a").exists()  # nothing written for bad input
