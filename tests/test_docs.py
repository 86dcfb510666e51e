"""The documentation: the generated scenario-file reference covers the schema; the pages
document what a new user could not find (issue 14, item 12)."""

from pathlib import Path
from typing import Any

import pytest

from omniservo.scenarios.reference import reference_markdown, table_keys
from omniservo.scenarios.schema import Scenario

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _schema_keys() -> set[str]:
    """Every dotted key of pydantic's own JSON schema of a scenario (an independent walk):
    ``camera.fx``, ``camera.cameras[i].fx``, ``control.gain.lambda0``, …"""
    schema = Scenario.model_json_schema()
    defs = schema["$defs"]
    keys: set[str] = set()

    def resolve(node: dict[str, Any]) -> list[dict[str, Any]]:
        if "$ref" in node:
            return resolve(defs[node["$ref"].split("/")[-1]])
        for union in ("anyOf", "oneOf", "allOf"):
            if union in node:
                return [n for sub in node[union] for n in resolve(sub)]
        return [node]

    def walk(node: dict[str, Any], prefix: str) -> None:
        for obj in resolve(node):
            if obj.get("type") == "array" and "items" in obj:
                for item in resolve(obj["items"]):
                    if "properties" in item:
                        walk(item, prefix + "[i]")
            for name, sub in obj.get("properties", {}).items():
                key = f"{prefix}.{name}" if prefix else name
                keys.add(key)
                walk(sub, key)

    walk(schema, "")
    return keys


def test_every_key_the_loader_accepts_is_in_the_reference() -> None:
    text = reference_markdown()
    keys = _schema_keys()
    assert len(keys) > 100
    missing = sorted(k for k in keys if f"`{k}`" not in text)
    assert not missing, missing
    # and the reference lists nothing the schema does not accept
    assert set(table_keys()) <= keys | {"camera.model"}, sorted(set(table_keys()) - keys)


def test_reference_rows_give_type_and_default() -> None:
    text = reference_markdown()
    assert "| `simulation.dt` | number, > 0, \\|value\\| ≤ 1000 s | `0.04` |" in text
    assert '`"perspective"`' in text and "required" in text


@pytest.mark.parametrize(
    ("page", "needles"),
    [
        ("scenarios.md", ["fx = f·|η|", "swapped_matches", "texels", "points = [3, 4, 5]"]),
        ("python.md", ["build_sensor", "world-frame", 'frame = "desired"', "omniservo.geometry", "Servo"]),
        ("concepts.md", ["Converged and settled", "noise floor", "current camera frame"]),
        ("cli.md", ["--format", "--version", "python -m omniservo", "sets aside"]),
    ],
)
def test_the_pages_document_what_was_missing(page: str, needles: list[str]) -> None:
    text = (DOCS / page).read_text(encoding="utf-8")
    for needle in needles:
        assert needle in text, (page, needle)


def test_servo_documents_its_default_reference() -> None:
    import omniservo

    doc = omniservo.Servo.__doc__ or ""
    assert "desired pose" in doc and "reference" in doc


def test_the_index_collects_every_page() -> None:
    index = (DOCS / "index.md").read_text(encoding="utf-8")
    assert ":glob:" in index and "\n**\n" in index


def _reference_sections() -> dict[str, str]:
    """The generated reference, section heading → section text."""
    parts = reference_markdown().split("\n## ")[1:]
    return {part.split("\n", 1)[0]: part.split("\n", 1)[1] for part in parts}


def test_every_robot_key_has_a_note() -> None:
    rows = [line for line in reference_markdown().splitlines() if line.startswith("| `robot")]
    assert len(rows) > 30
    empty = [row.split(" | ")[0] for row in rows if not row.rsplit(" | ", 1)[1].strip(" |")]
    assert not empty, empty


@pytest.mark.parametrize(
    ("table", "transform"),
    # the transforms the robot plant builds from each table (omniservo.robots.plant)
    [
        ("robot.base", "wMb"),
        ("robot.mount", "eMc"),
        ("robot.camera_pose", "wMc"),
        ("robot.target_mount", "eMo"),
    ],
)
def test_each_robot_pose_table_says_whose_pose_it_is(table: str, transform: str) -> None:
    intro = _reference_sections()[table].split("\n| key", 1)[0]
    assert f"`{transform}`" in intro, intro
    assert "camera pose in the world" not in intro.lower()
