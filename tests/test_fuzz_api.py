"""Malformed calls into the public API: wrong shapes, dtypes, None, NaN, NumPy scalars, huge and
empty arrays into the camera methods, ``simulate``, ``Servo``, ``CameraRig``,
``Observation.from_lines`` and ``load_scenario``.

Every call either works (and then returns no NaN the caller was not told about) or raises a
library error, ``ValueError`` or ``TypeError`` whose message is one line under 300 characters and
names the argument. A raw NumPy or Numba message, an ``AttributeError``, a ``RuntimeWarning``
(an error in this suite) or a silent NaN fails.
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import tomli_w
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from omniservo import CameraRig, OmniservoError, Servo, UnifiedCamera, load_scenario, simulate
from omniservo.observation import Observation
from omniservo.scenarios.loader import read_raw
from tests.fuzzing import FUZZ, MESSAGE_LIMIT, Verdict, conclude, innermost, short

ACCEPTED = (OmniservoError, ValueError, TypeError)
RAW_NUMPY = re.compile(
    r"cannot reshape|could not broadcast|operands could not|index \d+ is out of bounds|"
    r"setting an array element|invalid literal|must be real number|inhomogeneous|No implementation|"
    r"non-precise type|Cannot cast|ufunc|has no attribute|object arrays are not supported",
    re.IGNORECASE,
)


def refusal_problem(exc: BaseException, names: tuple[str, ...]) -> str | None:
    """Why ``exc`` is not a proper refusal of a call whose arguments are ``names``, or None."""
    if not isinstance(exc, ACCEPTED):
        return f"{type(exc).__name__} at {innermost(exc)}: {short(str(exc), 160)}"
    text = str(exc)
    if "\n" in text.strip():
        return f"multi-line message: {short(text, 160)}"
    if len(text) > MESSAGE_LIMIT:
        return f"message of {len(text)} characters"
    if RAW_NUMPY.search(text):
        return f"raw NumPy/Numba message ({type(exc).__name__} at {innermost(exc)}): {short(text, 160)}"
    if not any(re.search(rf"(?<![A-Za-z0-9_]){re.escape(n)}(?![A-Za-z0-9_])", text) for n in names):
        return f"message names none of {list(names)}: {short(text, 160)}"
    return None


def outcome(
    call: Callable[[], Any], names: tuple[str, ...], ok: Callable[[Any], str | None] | None
) -> Verdict:
    """Run ``call``: a refusal must pass :func:`refusal_problem`; a result must pass ``ok``
    (which returns a problem or None; ``ok=None`` means the call must be refused)."""
    try:
        value = call()
    except Exception as exc:
        problem = refusal_problem(exc, names)
        return Verdict("bad refusal" if problem else "refused", problem is not None, problem or "")
    if ok is None:
        return Verdict("accepted (must be refused)", True, short(value, 160))
    problem = ok(value)
    return Verdict("bad result" if problem else "works", problem is not None, problem or "")


def _finite(value: Any) -> str | None:
    arrays = value if isinstance(value, tuple) else (value,)
    for a in arrays:
        a = np.asarray(a)
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            return f"non-finite result {short(a, 120)}"
    return None


def _named(verdict: Verdict, request: pytest.FixtureRequest) -> Verdict:
    verdict.example = {"test": request.node.name}
    return verdict


# --------------------------------------------------------------------------- the camera methods
CAM = UnifiedCamera(400.0, 400.0, 320.0, 240.0, xi=0.8, width=640, height=480)
DIST = UnifiedCamera(400.0, 400.0, 320.0, 240.0, xi=0.8, width=640, height=480, k1=-0.2, p2=0.01)

POINT_METHODS = (
    "project",
    "project_normalized",
    "visible",
    "project_visible",
    "jacobian_project",
    "jacobian_normalized",
)
PIXEL_METHODS = ("lift", "lift_measured", "liftable", "normalize", "jacobian_lift")
NORMAL_METHODS = ("lift_normalized", "jacobian_lift_normalized", "to_pixels", "distort", "undistort")


def _masked_ok(camera: UnifiedCamera, method: str, arg: np.ndarray) -> Callable[[Any], str | None]:
    """A camera result may hold NaN only where the method's own mask says the input is unusable."""

    def ok(value: Any) -> str | None:
        if method in ("visible", "liftable"):
            return None if np.asarray(value).dtype == bool else "mask is not boolean"
        if method in POINT_METHODS:
            mask = camera.visible(arg)
        elif method in PIXEL_METHODS:
            mask = camera.liftable(arg)
        elif method in ("to_pixels", "distort"):
            mask = np.isfinite(np.asarray(arg, dtype=float)).all(-1)
        else:  # NaN outside a fisheye's circle or beyond the distortion's fold is documented
            return None
        arrays = value if isinstance(value, tuple) else (value,)
        for a in arrays:
            a = np.asarray(a)
            if a.dtype.kind != "f" or a.shape[: mask.ndim] != mask.shape:
                continue
            bad = ~np.isfinite(a).reshape(mask.shape + (-1,)).all(-1) & mask
            if bad.any():
                return f"NaN where the mask says usable: {short(arg[bad][:3], 120)}"
        return None

    return ok


def _argument(method: str) -> tuple[str, ...]:
    if method in POINT_METHODS:
        return ("X",)
    if method in PIXEL_METHODS:
        return ("uv",)
    return ("m", "m_d")


BAD_LAST_AXIS = st.tuples(
    st.lists(st.integers(0, 4), min_size=0, max_size=2), st.sampled_from([0, 1, 2, 3, 4, 8])
).map(lambda t: (*t[0], t[1]))

ELEMENTS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.sampled_from([0.0, 1e308, -1e308, 5e-324, 1.0, -1.0]),
)


@FUZZ
@given(
    method=st.sampled_from(POINT_METHODS + PIXEL_METHODS + NORMAL_METHODS),
    camera=st.sampled_from([CAM, DIST]),
    shape=BAD_LAST_AXIS,
    dtype=st.sampled_from(["float64", "float32", "int64", "int8", "complex128", "bool", "object"]),
    data=st.data(),
)
def test_camera_methods_on_any_array(
    method: str, camera: UnifiedCamera, shape: tuple[int, ...], dtype: str, data: st.DataObject
) -> None:
    """Any shape and dtype: a result with NaN only where masked, or a refusal naming the argument."""
    values = data.draw(hnp.arrays(np.float64, shape, elements=ELEMENTS))
    with np.errstate(all="ignore"), warnings.catch_warnings():  # the test's own casts may overflow
        warnings.simplefilter("ignore")
        arg = (
            values.astype(object)
            if dtype == "object"
            else values.astype(dtype)
            if dtype != "complex128"
            else values + 1j
        )
    names = _argument(method)
    want = 3 if method in POINT_METHODS else 2
    ok = (
        _masked_ok(camera, method, np.asarray(values))
        if shape[-1] == want and dtype != "complex128"
        else None
    )
    example = {"method": method, "shape": shape, "dtype": dtype, "values": short(values, 200)}
    verdict = outcome(lambda: getattr(camera, method)(arg), names, ok)
    verdict.example = example
    conclude("api camera", verdict)


ODD_ARGUMENTS = [None, "abc", [[1, 2, "x"]], {"x": 1}, 3.0, np.float64(2.0), [[[1.0, 2.0, 3.0]], [[1.0]]]]


@pytest.mark.parametrize("method", POINT_METHODS + PIXEL_METHODS + NORMAL_METHODS)
@pytest.mark.parametrize("arg", ODD_ARGUMENTS, ids=lambda a: short(a, 20))
def test_camera_methods_on_non_arrays(method: str, arg: Any, request: pytest.FixtureRequest) -> None:
    conclude(
        "api camera", _named(outcome(lambda: getattr(CAM, method)(arg), _argument(method), None), request)
    )


def test_huge_and_empty_point_arrays() -> None:
    """An empty (0, 3) array works; a large one works and keeps the mask promise."""
    empty = CAM.project(np.empty((0, 3)))
    assert empty.shape == (0, 2)
    X = np.random.default_rng(0).normal(size=(200_000, 3))
    uv, vis = CAM.project_visible(X)
    assert np.isfinite(uv[vis]).all()


@pytest.mark.parametrize(
    ("kwargs", "names", "works"),
    [
        ({"width": np.int64(640), "height": np.int32(480)}, ("width",), True),
        ({"fx": np.float32(400.0)}, ("fx",), True),
        ({"xi": np.float64(0.8)}, ("xi",), True),
        ({"width": 640.5}, ("width",), False),
        ({"width": True}, ("width",), False),
        ({"width": -1}, ("width",), False),
        ({"width": 10**30}, ("width",), False),
        ({"fx": None}, ("fx",), False),
        ({"fx": "400"}, ("fx",), False),
        ({"fx": np.nan}, ("fx",), False),
        ({"fx": 1e400}, ("fx",), False),
        ({"xi": -0.5}, ("xi",), False),
        ({"xi": np.array([0.8, 0.9])}, ("xi",), False),
        ({"k1": np.inf}, ("k1",), False),
        ({"max_angle_deg": 0.0}, ("max_angle_deg",), False),
        ({"max_angle_deg": "wide"}, ("max_angle_deg",), False),
    ],
    ids=lambda v: short(v, 40) if isinstance(v, dict) else None,
)
def test_unified_camera_constructor(
    kwargs: dict[str, Any], names: tuple[str, ...], works: bool, request: pytest.FixtureRequest
) -> None:
    base: dict[str, Any] = {"fx": 400.0, "fy": 400.0, "cx": 320.0, "cy": 240.0}

    def make() -> UnifiedCamera:
        cam = UnifiedCamera(**{**base, **kwargs})
        cam.project(np.array([[0.0, 0.0, 1.0]]))  # usable, not only constructed
        return cam

    def ok(cam: UnifiedCamera) -> str | None:
        for k, v in kwargs.items():
            if getattr(cam, k) != v:
                return f"{k} stored as {getattr(cam, k)!r}"
        return None

    conclude("api camera", _named(outcome(make, names, ok if works else None), request))


# ----------------------------------------------------------------------------------- simulate
SC = load_scenario("ibvs-perspective", ["simulation.iterations=8"])


def _sim_ok(result: Any) -> str | None:
    if not np.isfinite(result.final_pose).all() and not all(r == "diverged" for r in result.stop_reason):
        return f"non-finite final_pose with stop reasons {list(result.stop_reason)}"
    if not np.isfinite(result.poses).all() or not np.isfinite(result.twists).all():
        return "non-finite poses or twists in the result"
    if not all(result.messages):
        return "a trial without a message"
    return None


@pytest.mark.parametrize(
    ("call", "names", "ok"),
    [
        (lambda: simulate(None), ("scenario",), None),  # type: ignore[arg-type]
        (lambda: simulate(42), ("scenario",), None),  # type: ignore[arg-type]
        (lambda: simulate(Path("no/such/file.toml")), ("scenario", "no/such/file.toml"), None),
        (lambda: simulate(SC, initial=np.zeros(5)), ("initial",), None),
        (lambda: simulate(SC, initial=np.zeros((2, 7))), ("initial",), None),
        (lambda: simulate(SC, initial="abc"), ("initial",), None),
        (lambda: simulate(SC, initial=[[np.nan] * 6]), ("initial",), None),
        (lambda: simulate(SC, initial=np.zeros((0, 6))), ("initial",), None),
        (lambda: simulate(SC, initial=[[1e308, 0, -0.75, 0, 0, 0]]), ("initial",), _sim_ok),
        (lambda: simulate(SC, initial=[[1e300, 0, -0.75, 0, 0, 0]]), ("initial",), _sim_ok),
        (lambda: simulate(SC, trial_ids=[1.7]), ("trial_ids",), None),
        (lambda: simulate(SC, trial_ids=["a"]), ("trial_ids",), None),
        (lambda: simulate(SC, trial_ids=[-1]), ("trial_ids",), None),
        (lambda: simulate(SC, trial_ids=[0, 1]), ("trial_ids",), None),
        (lambda: simulate(SC, trial_ids=np.array([np.int64(3)])), ("trial_ids",), _sim_ok),
        (lambda: simulate(SC, initial=np.float64(1.0)), ("initial",), None),
        (lambda: simulate(SC, progress="yes"), ("progress",), None),
        (
            lambda: simulate(
                load_scenario("ibvs-perspective", ["control.gain=1e300", "simulation.iterations=8"])
            ),
            ("gain", "control.gain"),
            _sim_ok,
        ),
        (
            lambda: simulate(
                load_scenario("ibvs-perspective", ["simulation.dt=1e300", "simulation.iterations=8"])
            ),
            ("dt", "simulation.dt"),
            _sim_ok,
        ),
        (
            lambda: simulate(
                load_scenario("ibvs-perspective", ["initial.t=[1e300,0,0]", "simulation.iterations=8"])
            ),
            ("t", "initial.t"),
            _sim_ok,
        ),
        (
            lambda: simulate(load_scenario("ibvs-perspective", ["camera.xi=1e9", "simulation.iterations=8"])),
            ("xi", "camera.xi"),
            _sim_ok,
        ),
    ],
    ids=[
        "None",
        "int",
        "missing-path",
        "initial-5",
        "initial-2x7",
        "initial-str",
        "initial-nan",
        "initial-empty",
        "initial-1e308",
        "initial-1e300",
        "trial-ids-float",
        "trial-ids-str",
        "trial-ids-negative",
        "trial-ids-count",
        "trial-ids-int64",
        "initial-scalar",
        "progress-str",
        "gain-1e300",
        "dt-1e300",
        "t-1e300",
        "xi-1e9",
    ],
)
def test_simulate_misuse(
    call: Callable[[], Any], names: tuple[str, ...], ok: Any, request: pytest.FixtureRequest
) -> None:
    conclude("api simulate", _named(outcome(call, names, ok), request))


def test_xi_huge_is_not_reported_converged_far_from_the_goal() -> None:
    """Finding 8: ``xi = 1e9`` must not report convergence 0.35 m away from the goal."""
    try:
        sc = load_scenario("ibvs-perspective", ['camera.model="unified"', "camera.xi=1e9"])
        r = simulate(sc)
    except OmniservoError:
        return
    assert not (r.converged[0] and r.final_translation_error_m[0] > 1e-3), r.messages[0]


# ---------------------------------------------------------------------------------- the servo
IMG_SC = load_scenario("ibvs-perspective-images")


@pytest.mark.parametrize(
    ("call", "names", "ok"),
    [
        (lambda: Servo(None), ("scenario",), None),  # type: ignore[arg-type]
        (lambda: Servo("ibvs-perspective"), ("scenario",), None),  # type: ignore[arg-type]
        (lambda: Servo.from_scenario(42), ("scenario",), None),  # type: ignore[arg-type]
        (lambda: Servo(SC, eMc=np.eye(3)), ("eMc",), None),
        (lambda: Servo(SC, eMc=np.full((4, 4), np.nan)), ("eMc",), None),
        (lambda: Servo(SC, reference_pixels=np.zeros((3, 2))), ("reference_pixels",), None),
        (lambda: Servo(SC, reference_pixels="abc"), ("reference_pixels",), None),
        (lambda: Servo(SC, tracker_options={"nope": 1}), ("tracker_options",), None),
        (lambda: Servo(SC).step(None), ("step", "measurement"), None),
        (lambda: Servo(SC).step("abc"), ("step", "measurement"), None),
        (lambda: Servo(SC).step(np.zeros((4, 3))), ("step", "measurement"), None),
        (lambda: Servo(SC).step(np.zeros((0, 2))), ("step", "measurement"), None),
        (lambda: Servo(SC).step(np.full((4, 2), 1e308)).twist, ("step",), _finite),
        (lambda: Servo(SC).step(np.full((4, 2), np.nan)).twist, ("step",), _finite),
        (
            lambda: (
                Servo(SC).step(np.array([[300, 200], [340, 200], [340, 240], [300, 240]], np.int64)).twist
            ),
            ("step",),
            _finite,
        ),
        (lambda: Servo(IMG_SC).step(np.zeros((480, 640))), ("step", "measurement", "image"), None),
        (lambda: Servo(IMG_SC).step(np.zeros((480, 640), np.uint16)), ("step", "measurement", "image"), None),
        (lambda: Servo(IMG_SC).step(np.zeros((12, 12), np.uint8)).twist, ("step", "image"), _finite),
        (
            lambda: Servo(IMG_SC).step(np.zeros((480, 640, 5), np.uint8)),
            ("step", "measurement", "image"),
            None,
        ),
    ],
    ids=[
        "None",
        "str",
        "from-int",
        "eMc-3x3",
        "eMc-nan",
        "ref-3x2",
        "ref-str",
        "tracker-option",
        "step-None",
        "step-str",
        "step-4x3",
        "step-empty",
        "step-huge",
        "step-nan",
        "step-int-pixels",
        "step-float-image",
        "step-uint16-image",
        "step-tiny-image",
        "step-5-channels",
    ],
)
def test_servo_misuse(
    call: Callable[[], Any], names: tuple[str, ...], ok: Any, request: pytest.FixtureRequest
) -> None:
    conclude("api servo", _named(outcome(call, names, ok), request))


def test_servo_float_image_says_uint8() -> None:
    """Finding 7: a float64 image is refused as an image of the wrong dtype, not as pixels."""
    with pytest.raises(ACCEPTED) as info:
        Servo(IMG_SC).step(np.zeros((480, 640)))
    assert "uint8" in str(info.value), str(info.value)


# ------------------------------------------------------------------------------------ the rig
RIG = CameraRig.from_poses([CAM], np.zeros((1, 6)))
RIG_POINTS = np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0], [0.0, 0.1, 1.0]])


@pytest.mark.parametrize(
    ("call", "names", "ok"),
    [
        (lambda: CameraRig((), np.zeros((0, 4, 4))), ("cameras",), None),
        (lambda: CameraRig((CAM,), np.eye(4)), ("rMc",), None),
        (lambda: CameraRig((None,), np.eye(4)[None]), ("cameras",), None),  # type: ignore[arg-type]
        (lambda: CameraRig(("cam",), np.eye(4)[None]), ("cameras",), None),  # type: ignore[arg-type]
        (lambda: CameraRig((CAM,), "abc"), ("rMc",), None),  # type: ignore[arg-type]
        (lambda: CameraRig((CAM,), np.full((1, 4, 4), np.nan)), ("rMc",), None),
        (lambda: CameraRig.from_poses([CAM], np.zeros(5)), ("poses",), None),
        (lambda: CameraRig.from_poses([CAM], [[np.nan] * 6]), ("poses",), None),
        (lambda: CameraRig.from_poses([CAM, CAM], np.zeros((1, 6))), ("poses", "rMc"), None),
        (lambda: CameraRig.from_poses([CAM], [[1e308, 0, 0, 0, 0, 0]]), ("poses", "rMc"), None),
        (
            lambda: RIG.observe(np.eye(3), RIG_POINTS, RIG.features(np.eye(4), RIG_POINTS)),
            ("wMs",),
            None,
        ),
        (
            lambda: CameraRig.from_poses([CAM], np.zeros((1, 6))).features(np.eye(4), np.zeros((3, 2))),
            ("points_w",),
            None,
        ),
        (lambda: CameraRig.from_poses([CAM], np.zeros((1, 6))).camera_poses("abc"), ("wMr",), None),
    ],
    ids=[
        "empty",
        "rMc-4x4",
        "camera-None",
        "camera-str",
        "rMc-str",
        "rMc-nan",
        "poses-5",
        "poses-nan",
        "poses-count",
        "poses-1e308",
        "observe-wMs-3x3",
        "features-points-2d",
        "camera-poses-str",
    ],
)
def test_rig_misuse(
    call: Callable[[], Any], names: tuple[str, ...], ok: Any, request: pytest.FixtureRequest
) -> None:
    conclude("api rig", _named(outcome(call, names, ok), request))


# ----------------------------------------------------------------------- observations of lines
def _lines_ok(obs: Observation) -> str | None:
    for name in ("directions", "moments", "rho", "points"):
        a = getattr(obs, name)
        if a is not None and not np.isfinite(a).all():
            return f"{name} not finite"
    return None


@pytest.mark.parametrize(
    ("origins", "directions", "depth", "works"),
    [
        (np.zeros((4, 3)), np.tile([0.0, 0.0, 1.0], (4, 1)), None, True),
        (np.zeros((4, 3)), np.zeros((4, 2)), None, False),
        (np.zeros((4, 3)), np.zeros((4, 3)), None, False),  # zero directions have no line
        (np.zeros((4, 3)), np.full((4, 3), np.nan), None, False),
        (np.zeros((4, 3)), np.full((4, 3), 1e308), None, False),
        (np.zeros((4, 3)), np.tile([0.0, 0.0, 1.0], (4, 1)), np.ones(3), False),
        (np.zeros((4, 3)), np.tile([0.0, 0.0, 1.0], (4, 1)), np.full(4, np.nan), False),
        (np.zeros((4, 3)), np.tile([0.0, 0.0, 1.0], (4, 1)), -np.ones(4), False),
        (np.zeros((4, 3)), np.tile([0.0, 0.0, 1.0], (4, 1)), "deep", False),
        (None, np.tile([0.0, 0.0, 1.0], (4, 1)), None, False),
        (np.zeros((0, 3)), np.zeros((0, 3)), None, False),
        (np.zeros(8), np.zeros(8), None, False),
        ([[0, 0, "x"]], [[0, 0, 1]], None, False),
    ],
    ids=[
        "valid",
        "directions-4x2",
        "zero-directions",
        "nan-directions",
        "huge-directions",
        "depth-count",
        "depth-nan",
        "depth-negative",
        "depth-str",
        "origins-None",
        "empty",
        "flat-8",
        "origins-str",
    ],
)
def test_observation_from_lines(
    origins: Any, directions: Any, depth: Any, works: bool, request: pytest.FixtureRequest
) -> None:
    names = ("origins", "directions", "depth")
    call = lambda: Observation.from_lines(origins, directions, depth)  # noqa: E731
    conclude("api observation", _named(outcome(call, names, _lines_ok if works else None), request))


# ------------------------------------------------------------------------------ load_scenario
@pytest.mark.parametrize(
    ("call", "names"),
    [
        (lambda: load_scenario(None), ("scenario", "name_or_path")),  # type: ignore[arg-type]
        (lambda: load_scenario(42), ("scenario", "name_or_path", "42")),  # type: ignore[arg-type]
        (lambda: load_scenario("ibvs-perspective", "camera.fx=1"), ("overrides",)),  # type: ignore[arg-type]
        (lambda: load_scenario("ibvs-perspective", [None]), ("overrides", "--set")),  # type: ignore[list-item]
        (lambda: load_scenario("ibvs-perspective", ["camera.fx"]), ("--set", "camera.fx")),
        (lambda: load_scenario("ibvs-perspective", ['camera.fx="' + "x" * 500_000 + '"']), ("camera.fx",)),
        (lambda: load_scenario("ibvs-perspective", ["camera.fx=" + "9" * 5000]), ("camera.fx",)),
        (lambda: load_scenario("ibvs-perspective", ['name="[/]"', "camera.fx=-1"]), ("camera.fx",)),
        (lambda: load_scenario("ibvs-perspective", ["camera.p2=-1e308"]), ("camera.p2", "p2")),
        (lambda: load_scenario("ibvs-perspective", ["target.random.count=1000000"]), ("target",)),
        (lambda: load_scenario("no-such-scenario[/]"), ("no-such-scenario[/]",)),
    ],
    ids=[
        "None",
        "int",
        "overrides-str",
        "override-None",
        "override-no-value",
        "override-500KB",
        "override-5000-digits",
        "markup-name",
        "p2-1e308",
        "points-and-random",
        "missing-markup",
    ],
)
def test_load_scenario_misuse(
    call: Callable[[], Any], names: tuple[str, ...], request: pytest.FixtureRequest
) -> None:
    conclude("api load_scenario", _named(outcome(call, names, None), request))


def test_bom_prefixed_file_loads(tmp_path: Path) -> None:
    """Finding 7: a UTF-8 byte order mark before the TOML is read (or refused saying so)."""
    raw, _ = read_raw("ibvs-perspective")
    path = tmp_path / "bom.toml"
    path.write_text("\ufeff" + tomli_w.dumps(raw), encoding="utf-8")
    try:
        sc = load_scenario(path)
    except OmniservoError as exc:
        assert re.search(r"BOM|byte.order.mark", str(exc), re.IGNORECASE), str(exc)
        return
    assert sc == load_scenario("ibvs-perspective")
