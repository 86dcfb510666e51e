"""The scenario-file reference, generated from the schema itself (:mod:`omniservo.scenarios.schema`).

:func:`reference_markdown` walks the pydantic models of a :class:`~omniservo.scenarios.schema.Scenario`
and writes one section per table (one per camera model), one row per key: its type and range
(from the field's annotation and constraints, the stated limits included), its default, and
the comment the schema gives it. The documentation site builds its scenario-file page from it,
so the page cannot drift from what the loader accepts. :func:`table_keys` lists every dotted
key of a table class the same way.
"""

from __future__ import annotations

import inspect
import io
import re
import tokenize
import types
import typing
from collections.abc import Iterator
from typing import Any

from annotated_types import Ge, Gt, Le, Lt, MaxLen, MinLen
from pydantic import BaseModel
from pydantic.fields import FieldInfo

from omniservo.scenarios import camera_schema, schema, sweep_schema

__all__ = ["reference_markdown", "table_keys"]

_TABLES: tuple[tuple[str, type[BaseModel], str], ...] = (
    ("(top level)", schema.Scenario, ""),
    ('[camera] model = "perspective"', camera_schema.PerspectiveCameraCfg, "camera"),
    ('[camera] model = "unified"', camera_schema.UnifiedCameraCfg, "camera"),
    ('[camera] model = "mirror"', camera_schema.MirrorCameraCfg, "camera"),
    ('[camera] model = "rig"', camera_schema.RigCameraCfg, "camera"),
    ('[[camera.cameras]] model = "perspective"', camera_schema.RigPerspectiveCfg, "camera.cameras[i]"),
    ('[[camera.cameras]] model = "unified"', camera_schema.RigUnifiedCfg, "camera.cameras[i]"),
    ('[[camera.cameras]] model = "mirror"', camera_schema.RigMirrorCfg, "camera.cameras[i]"),
    ('[camera] model = "generalised"', camera_schema.GeneralisedCameraCfg, "camera"),
    ("camera.centres_on_sphere", camera_schema.CentreSphereCfg, "camera.centres_on_sphere"),
    ("[target]", schema.TargetCfg, "target"),
    ("target.random", schema.RandomPointsCfg, "target.random"),
    ("target.pattern", schema.PatternCfg, "target.pattern"),
    ("[desired]", schema.PoseCfg, "desired"),
    ("[initial]", schema.InitialPoseCfg, "initial"),
    ("[control]", schema.ControlCfg, "control"),
    ("control.gain (adaptive)", schema.AdaptiveGainCfg, "control.gain"),
    ("[simulation]", schema.SimulationCfg, "simulation"),
    ("[homography]", schema.HomographyCfg, "homography"),
    ("[invariants]", schema.InvariantsCfg, "invariants"),
    ("[plucker]", schema.PluckerCfg, "plucker"),
    ("[imaging]", schema.ImagingCfg, "imaging"),
    ("[pbvs]", schema.PBVSCfg, "pbvs"),
    ("[robot]", schema.RobotCfg, "robot"),
    ("robot.base", schema.PoseCfg, "robot.base"),
    ("robot.mount", schema.PoseCfg, "robot.mount"),
    ("robot.camera_pose", schema.PoseCfg, "robot.camera_pose"),
    ("robot.target_mount", schema.PoseCfg, "robot.target_mount"),
    ("robot.posture", schema.PostureCfg, "robot.posture"),
    ("[sweep]", sweep_schema.SweepCfg, "sweep"),
    ("sweep.grid", sweep_schema.SweepGridCfg, "sweep.grid"),
    ("sweep.variants = [{name, set}, …]", sweep_schema.SweepVariantCfg, "sweep.variants[i]"),
)
"""Every table of a scenario file: its heading, its schema class and the dotted prefix of its keys."""


NOTES: dict[str, str] = {
    "name": "names the run; `runs/<name>` is the default output folder",
    "description": "one line for `omniservo list`",
    "scheme": "the feature and law (see the concepts page)",
    "camera": "one of the `[camera]` tables below, chosen by `model`",
    "camera.fx": "focal length in pixels along u",
    "camera.fy": "focal length in pixels along v",
    "camera.cx": "principal point (px)",
    "camera.cy": "principal point (px)",
    "camera.skew": "u = fx x + skew y + cx (OpenCV's K convention)",
    "camera.width": "pixels outside the image are not visible",
    "camera.height": "pixels outside the image are not visible",
    "camera.max_angle_deg": "field of view from the optical axis",
    "camera.xi": "ξ of the unified model; > 1 is a fisheye",
    "camera.mirror": "the mirror shape (Benhimane–Malis Table I)",
    "camera.p": "mirror parameter (m)",
    "camera.d": "distance between the mirror's foci (m); hyperbolic and elliptic only (a parabola has none)",
    "camera.f": "the real camera's focal length in pixels: NOT the model's fx (fx = f·|η| of Table I, "
    "e.g. 2pf for a parabolic mirror; `omniservo.build_sensor(scenario).fx` gives it)",
    "camera.aspect": "fy / fx of the real camera",
    "camera.cameras": "the rig's cameras, each a `[[camera.cameras]]` table below",
    "camera.cameras[i].points": "the target points this camera measures "
    "(default: those it sees at the desired pose)",
    "camera.cameras[i].t": "camera position in the rig frame (m)",
    "camera.cameras[i].thetau": "camera orientation in the rig frame, θu (rad)",
    "camera.cameras[i].thetau_deg": "the same in degrees",
    "camera.centres": "projection centres of a ray camera (sensor frame, m)",
    "target.points": "target points, world frame (m)",
    "target.random": "points drawn in a spherical shell (table below)",
    "target.pattern": "a printed tag grid or checkerboard (table below)",
    "target.pattern.texels": "texture resolution: texels per marker module, or per quarter checker square",
    "desired.t": "desired camera (or rig) position in the world (m)",
    "desired.thetau": "orientation as a rotation vector θu (rad, ‖θu‖ ≤ π)",
    "desired.thetau_deg": "θu in degrees",
    "desired.rxyz_deg": "ViSP's Rxyz Euler angles, R = Rx·Ry·Rz (degrees)",
    "initial.t": 'initial position (m), in the world or, with frame = "desired", in the desired frame',
    "initial.thetau": "orientation as a rotation vector θu (rad, ‖θu‖ ≤ π)",
    "initial.thetau_deg": "θu in degrees",
    "initial.rxyz_deg": "ViSP's Rxyz Euler angles, R = Rx·Ry·Rz (degrees)",
    "initial.frame": "the frame the initial pose is given in",
    "control.gain": "λ (1/s), or an adaptive gain table",
    "control.interaction": "which L̂ the law inverts",
    "control.depth": "ranges used in L̂: true, desired, or a constant (m)",
    "control.dof": "controlled vx vy vz wx wy wz",
    "control.rcond": "pseudo-inverse threshold (relative to the largest singular value)",
    "control.max_linear": "saturation of each translational component (m/s), direction kept",
    "control.max_angular": "saturation of each rotational component (rad/s)",
    "control.max_angular_deg": "the same in deg/s",
    "control.gain.lambda0": "gain at ‖e‖ = 0",
    "control.gain.lambda_inf": "gain as ‖e‖ → ∞",
    "control.gain.slope0": "slope of λ(‖e‖) at 0",
    "simulation.dt": "period (s)",
    "simulation.iterations": "at most this many iterations",
    "simulation.stop_error": "converged when ‖e‖ < stop_error; 0 runs every iteration "
    "(then judged by the settle criterion)",
    "simulation.noise_px": "Gaussian pixel noise σ (px)",
    "simulation.seed": "seed of every noise stream",
    "simulation.diverge_ratio": "diverged when ‖e‖ exceeds this times its initial value",
    "simulation.swapped_matches": "pairs of point indices whose measurements are exchanged at every "
    "iteration: wrong matches (outliers), e.g. for RANSAC",
    "homography.lambda_v": "gain λv of eq. (16); default: [control] gain",
    "homography.lambda_w": "gain λω of eq. (16); default: [control] gain",
    "homography.control_point": "the reference ray of eq. (11): the normalised mean, or a point index",
    "homography.ransac": "robust estimation of H (per trial)",
    "homography.ransac_threshold_deg": "angular inlier threshold on the sphere (deg)",
    "homography.refine": "least-squares refinement of the DLT on the sphere",
    "invariants.translation_feature": "the translation invariants of Tahri et al. 2013",
    "invariants.rotation": "rotation feature: N points or the two-point baseline (Sec. 3.1.2)",
    "plucker.parametrisation": "lines referred to each camera centre, or to P⊥ (no centres needed)",
    "plucker.components": "which halves of the Plücker lines the task uses",
    "plucker.bias": "compensate B with dP⊥/dt ≈ −λ(P⊥ − P⊥*) (generalised only)",
    "robot": "the robot carrying the sensor or the target (`[robot]` below; the `robots` extra)",
    "robot.model": "an arm of example-robot-data by name (`panda`, `ur3`, `ur5`, `ur10`, `xarm7`) "
    'or `"unicycle"`',
    "robot.urdf": "instead of `model`: a URDF file by path (relative to the working folder)",
    "robot.end_effector": "the frame carrying the sensor (eye-in-hand) or the target (eye-to-hand); "
    "required with `urdf`; defaults: `panda_hand_tcp` (Panda), `tool0` (UR), `link_eef` (xArm7)",
    "robot.q0": "the initial joint positions (rad, or m for a prismatic joint; a unicycle's x, y, θ): "
    "the initial sensor pose follows from them, no `[initial]` table",
    "robot.q0_deg": "the same in degrees (every value is converted)",
    "robot.base": "the robot base's pose in the world, `wMb` (table below)",
    "robot.mount": "eye-in-hand: the camera's (or rig's) pose on the end effector, `eMc` (table below)",
    "robot.configuration": "the camera on the end effector, or fixed in the world looking at a target "
    "the robot carries",
    "robot.camera_pose": "eye-to-hand, required: the fixed camera's pose in the world, `wMc` (table below)",
    "robot.target_mount": "eye-to-hand, required: the target's pose on the end effector, `eMo` (table below)",
    "robot.joint_limits": "stop a trial at a limit, avoid the limits in the null space, a QP with hard "
    "limits, or only the velocity limits",
    "robot.limit_margin": '`"qp"`: the distance kept from every limit after one period (rad or m)',
    "robot.posture": "a rest posture reached in the null space of the task (table below)",
    "robot.max_speed": "unicycle: the largest forward speed |v| (m/s)",
    "robot.max_turn": "unicycle: the largest turn rate |ω| (rad/s)",
    "robot.posture.q": "the rest joint positions (rad or m)",
    "robot.posture.q_deg": "the same in degrees (every value is converted)",
    "robot.posture.gain": "gain of the posture task (1/s)",
}
"""Notes for keys whose schema line carries no comment (a key's own comment is used otherwise)."""

_POSE_TABLES: dict[str, str] = {
    "desired": "The desired camera (or rig) pose `wMc*` in the world (eye-to-hand: in the target's frame).",
    "initial": 'The initial camera (or rig) pose, in the world or, with `frame = "desired"`, in the desired '
    "frame; not with a `[robot]` (its `q0` gives the initial pose).",
    "robot.base": "The robot base's pose in the world, `wMb` (default: the identity).",
    "robot.mount": "Eye-in-hand: the camera's (or rig's) pose on the end effector, `eMc` "
    "(default: the identity).",
    "robot.camera_pose": "Eye-to-hand: the fixed camera's pose in the world, `wMc`.",
    "robot.target_mount": "Eye-to-hand: the target's pose on the end effector, `eMo`.",
}
"""What each pose table is the pose of: they share one schema class, so its docstring cannot say."""

for _prefix in _POSE_TABLES:
    if _prefix.startswith("robot."):
        NOTES[f"{_prefix}.t"] = "translation (m)"
        NOTES[f"{_prefix}.thetau"] = "rotation as a rotation vector θu (rad, ‖θu‖ ≤ π)"
        NOTES[f"{_prefix}.thetau_deg"] = "θu in degrees"


def table_keys() -> Iterator[str]:
    """Every dotted key the schema accepts (``camera.cameras[i].fx``, ``control.gain.lambda0``, …),
    table by table as in :data:`_TABLES`."""
    for _, model, prefix in _TABLES:
        for name in model.model_fields:
            yield f"{prefix}.{name}" if prefix else name


def reference_markdown() -> str:
    """The reference as MyST Markdown: a section per table, a row per key."""
    out = [
        "# Scenario-file reference",
        "",
        "Generated from the schema (`omniservo.scenarios.schema`) when the documentation is built:",
        "every key the loader accepts is listed, with its type, range and default. Unknown keys,",
        "wrong types, NaN and infinities are refused (see [the scenario files](../scenarios.md) for",
        "the conventions). `--set table.key=value` reaches any of these keys.",
        "",
    ]
    for heading, model, prefix in _TABLES:
        out += [f"## {heading}", ""]
        doc = inspect.getdoc(model) if model.__doc__ and model.__doc__ != BaseModel.__doc__ else None
        if prefix in _POSE_TABLES:
            rotation = "at most one rotation key; none: no rotation"
            doc = f"{_POSE_TABLES[prefix]} Translation `t` (m) and {rotation}."
        if doc:
            out += [" ".join(_rst_to_md(doc).split()), ""]
        comments = _field_comments(model)
        out += ["| key | type and range | default | notes |", "|---|---|---|---|"]
        for name, field in model.model_fields.items():
            key = f"{prefix}.{name}" if prefix else name
            note = NOTES.get(key, comments.get(name, ""))
            out.append(
                f"| `{key}` | {_cell(_describe_type(field.annotation, field.metadata))} | "
                f"{_cell(_default(field))} | {_cell(note)} |"
            )
        out.append("")
    return "\n".join(out)


def _rst_to_md(text: str) -> str:
    """reST roles and literals of a docstring as Markdown code."""
    text = re.sub(r":[a-z]+:`~?([^`]+)`", r"`\1`", text)
    return text.replace("``", "`")


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _default(field: FieldInfo) -> str:
    if field.is_required():
        return "required"
    value = field.get_default(call_default_factory=True)
    if value is None:
        return "not set"
    if isinstance(value, BaseModel):
        return "the table's defaults"
    return f"`{value!r}`".replace("'", '"')


def _field_comments(model: type[BaseModel]) -> dict[str, str]:
    """The trailing ``# comment`` of each field line in the class body (and its bases')."""
    comments: dict[str, str] = {}
    for cls in reversed(model.__mro__):
        if not (isinstance(cls, type) and issubclass(cls, BaseModel)) or cls.__module__ != schema.__name__:
            continue
        try:
            source = inspect.getsource(cls)
        except (OSError, TypeError):
            continue
        field = None
        for tok in tokenize.generate_tokens(io.StringIO(source).readline):
            if tok.type == tokenize.NAME and tok.start[1] == 4 and tok.string in cls.__annotations__:
                field = tok.string
            elif tok.type == tokenize.COMMENT and field is not None and tok.start[1] > 4:
                comments[field] = _rst_to_md(tok.string.lstrip("# ").strip())
            elif tok.type == tokenize.NEWLINE:
                field = None
    return comments


def _describe_type(annotation: Any, metadata: list[Any] | None = None) -> str:
    """A short description of an annotated type: ``number > 0, |value| ≤ 1e+06 m``."""
    constraints = list(metadata or [])
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        base, *extra = typing.get_args(annotation)
        flat: list[Any] = []
        for item in extra:
            flat += list(item.metadata) if isinstance(item, FieldInfo) else [item]
        return _describe_type(base, [*flat, *constraints])
    if origin in (typing.Union, types.UnionType):
        parts = [a for a in typing.get_args(annotation) if a is not type(None)]
        described = " or ".join(dict.fromkeys(_describe_type(p) for p in parts))
        return _with_constraints(described, constraints)
    if origin is typing.Literal:
        return " | ".join(f"`{v!r}`".replace("'", '"') for v in typing.get_args(annotation))
    if origin is list:
        (item,) = typing.get_args(annotation)
        return _with_constraints(f"list of ({_describe_type(item)})", constraints, length=True)
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return "table"
    names = {float: "number", int: "integer", bool: "true/false", str: "string"}
    name = names.get(annotation, getattr(annotation, "__name__", str(annotation)))
    return _with_constraints(name, constraints)


def _with_constraints(text: str, constraints: list[Any], length: bool = False) -> str:
    bits = []
    for c in constraints:
        if isinstance(c, Gt):
            bits.append(f"> {c.gt}")
        elif isinstance(c, Ge):
            bits.append(f"≥ {c.ge}")
        elif isinstance(c, Lt):
            bits.append(f"< {c.lt}")
        elif isinstance(c, Le):
            bits.append(f"≤ {c.le}")
        elif isinstance(c, MinLen):
            bits.append(f"at least {c.min_length} items" if length else f"length ≥ {c.min_length}")
        elif isinstance(c, MaxLen):
            bits.append(f"at most {c.max_length} items" if length else f"length ≤ {c.max_length}")
        else:
            limit = _stated_limit(c)
            if limit:
                bits.append(limit)
    return f"{text}, {', '.join(bits)}" if bits else text


def _stated_limit(validator: Any) -> str:
    """``|value| ≤ L unit`` for a check made by the schema's ``_within`` (read from its closure)."""
    func = getattr(validator, "func", None)
    cells = getattr(func, "__closure__", None) or ()
    names = getattr(getattr(func, "__code__", None), "co_freevars", ())
    values = dict(zip(names, (c.cell_contents for c in cells), strict=False))
    if "limit" not in values:
        return ""
    return f"|value| ≤ {values['limit']:g}{values.get('unit', '')}"
