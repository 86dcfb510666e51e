"""The sources a kernel is built from (omniservo._kernel_sources), on small packages written here.

Each case is a package named ``omniservo`` in a temporary folder whose files are compiled (not
imported) so that the functions carry their file names; the expected file sets are worked out
by hand from the sources below.
"""

from __future__ import annotations

import textwrap
from pathlib import Path
from types import FunctionType

import pytest

import omniservo
from omniservo._kernel_sources import KernelSources

FILES = {
    "__init__.py": "from omniservo.big import everything\n",
    "big.py": "import numpy as np\nfrom omniservo.d import other\neverything = other\n",
    "a.py": """
        import numpy as np
        from omniservo.b import helper
        from omniservo.d import other
        from . import e
        from .f import wrap

        LOCAL = 2.0

        def kernel(x):
            return helper(x) * LOCAL + np.sin(x)

        def unrelated(x):
            return other(x)

        def via_module(x):
            return e.twice(x)

        wrapped = wrap(kernel)

        def uses_wrapped(x):
            return wrapped(x)

        def factory(y):
            def inner(x):
                return x + y
            return inner
        """,
    "b.py": """
        from omniservo.c import SCALE

        def helper(x):
            return ping(x)

        def ping(x):
            return pong(x - 1) * SCALE if x > 0 else x

        def pong(x):
            return ping(x)
        """,
    "c.py": "from omniservo.g import BASE\nSCALE = BASE * 3.0\n",
    "d.py": "def other(x):\n    return -x\n",
    "e.py": "from omniservo.c import SCALE\n\ndef twice(x):\n    return 2 * x * SCALE\n",
    "f.py": "def wrap(fn):\n    return fn\n",
    "g.py": "BASE = 1.5\n",
}


def _write(root: Path) -> Path:
    package = root / "omniservo"
    package.mkdir(parents=True)
    for name, text in FILES.items():
        (package / name).write_text(textwrap.dedent(text))
    return package


def _functions(path: Path) -> dict[str, FunctionType]:
    namespace: dict = {"__name__": "x", "wrap": lambda fn: fn}
    source = path.read_text()
    # Only the code objects (their file name and lines) are needed: the imports become blank
    # lines, so that every line keeps its number.
    lines = ["\n" if line.startswith(("from ", "import ")) else line for line in source.splitlines(True)]
    exec(compile("".join(lines), str(path), "exec"), namespace)
    return {name: value for name, value in namespace.items() if isinstance(value, FunctionType)}


@pytest.fixture
def package(tmp_path: Path) -> Path:
    return _write(tmp_path)


def test_a_kernel_is_built_from_the_files_of_the_names_it_uses(package: Path) -> None:
    a = _functions(package / "a.py")
    sources = KernelSources(package)
    # helper → ping (b) → SCALE (c) → BASE (g); numpy is outside the package; d is not used.
    assert sources.files_of(a["kernel"]) == {"a.py", "b.py", "c.py", "g.py"}
    assert sources.files_of(a["unrelated"]) == {"a.py", "d.py"}
    # e.twice through the module e: every binding of e, hence c and g.
    assert sources.files_of(a["via_module"]) == {"a.py", "e.py", "c.py", "g.py"}
    # A top-level assignment counts the names of its value: wrap (f) and kernel's sources.
    assert sources.files_of(a["uses_wrapped"]) == {"a.py", "b.py", "c.py", "f.py", "g.py"}


def test_a_kernel_with_free_variables_counts_its_whole_module(package: Path) -> None:
    inner = _functions(package / "a.py")["factory"](1.0)
    assert inner.__code__.co_freevars == ("y",)
    assert KernelSources(package).files_of(inner) == {"a.py", "b.py", "c.py", "d.py", "e.py", "f.py", "g.py"}


def test_mutual_recursion_ends_and_keeps_every_file(package: Path) -> None:
    """pong uses ping, which uses pong and SCALE: either way round, the cycle ends and SCALE's
    files are kept (a search cut short at the cycle would lose them for one of the two)."""
    b = _functions(package / "b.py")
    sources = KernelSources(package)
    assert sources.files_of(b["pong"]) == {"b.py", "c.py", "g.py"}
    assert sources.files_of(b["ping"]) == {"b.py", "c.py", "g.py"}


def test_the_hash_changes_with_a_used_file_only(package: Path) -> None:
    kernel = _functions(package / "a.py")["kernel"]
    first = KernelSources(package)
    digest = first.hash_of(first.files_of(kernel))  # type: ignore[arg-type]
    (package / "d.py").write_text("def other(x):\n    return x\n")
    again = KernelSources(package)
    assert again.hash_of(again.files_of(kernel)) == digest  # type: ignore[arg-type]
    (package / "g.py").write_text("BASE = 2.5\n")
    edited = KernelSources(package)
    assert edited.hash_of(edited.files_of(kernel)) != digest  # type: ignore[arg-type]


def test_a_function_outside_the_package_has_no_sources(package: Path, tmp_path: Path) -> None:
    outside = tmp_path / "elsewhere.py"
    outside.write_text("def f(x):\n    return x\n")
    assert KernelSources(package).files_of(_functions(outside)["f"]) is None


def test_the_fused_ibvs_loop_is_built_without_the_invariants_module() -> None:
    """On the real package: the point-IBVS loop inlines the camera model, the law and the fused
    loop's shared parts, and nothing of the invariants scheme (so editing it keeps the loop)."""
    from omniservo.sim.fused.points import _run_kernel

    (build,) = (cell.cell_contents for cell in _run_kernel.__closure__)
    files = KernelSources(Path(omniservo.__file__).parent).files_of(build.py_func)
    assert files is not None
    # the camera model's compiled helpers (project_one, lift_one) are in cameras/projection.py
    assert {"sim/fused/points.py", "sim/fused/central.py", "cameras/projection.py", "control.py"} <= files
    assert "features/invariants.py" not in files
    assert "features/rotation_vector.py" not in files
    assert "features/virtual_points.py" not in files
