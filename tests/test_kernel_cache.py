"""The on-disk cache of compiled kernels never runs a kernel built from older sources.

The end-to-end check: a copy of the package runs a short simulation in a fresh interpreter;
then ``project_one`` (a helper that the kernels of other modules inline) is edited in the copy
so that it doubles the pixel abscissa, and the simulation runs again. Both runs share one user
cache root, so only the hash of the package's sources can tell their kernels apart. The other
tests check the choice of the folder, the fallbacks and the pruning directly.
"""

from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numba
import pytest

import omniservo
from omniservo import _cache

# A few iterations of a camera-rig scenario: the rig's observation kernel (cameras/rig.py)
# inlines project_one from cameras/unified.py.
SCENARIO = "comport-nonoverlapping-stereo"
RUN = f"""
import json, time
t0 = time.perf_counter()
import numba
import omniservo
sc = omniservo.load_scenario("{SCENARIO}", ["simulation.iterations=5"])
r = omniservo.simulate(sc)
print(json.dumps({{
    "package": omniservo.__file__,
    "cache_dir": numba.config.CACHE_DIR,
    "error_norm": r.error_norm[0].tolist(),
    "final_pose": r.final_pose[0].tolist(),
    "seconds": time.perf_counter() - t0,
}}))
"""


def _run(package_root: Path, cache_home: Path) -> dict:
    env = {key: value for key, value in os.environ.items() if not key.startswith("NUMBA_")}
    env.update(PYTHONPATH=str(package_root), XDG_CACHE_HOME=str(cache_home))
    done = subprocess.run(
        [sys.executable, "-c", RUN], env=env, capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def _double_pixel_u(package: Path) -> Path:
    """Rename ``project_one`` and define it anew as the old one with ``u`` doubled; its file."""
    defining = []
    for path in sorted(package.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        defining += [
            (path, node)
            for node in tree.body
            if isinstance(node, ast.FunctionDef) and node.name == "project_one"
        ]
    assert len(defining) == 1, f"project_one should be defined once, found {len(defining)}"
    path, node = defining[0]
    rig = package / "cameras" / "rig.py"
    assert path != rig and "project_one(" in rig.read_text(encoding="utf-8"), (
        f"{SCENARIO} should run a kernel of cameras/rig.py that inlines project_one from another module"
    )
    source = path.read_text(encoding="utf-8")
    lines = source.splitlines(keepends=True)
    assert lines[node.lineno - 1].startswith("def project_one(")
    lines[node.lineno - 1] = lines[node.lineno - 1].replace("def project_one(", "def _project_one_before(")
    decorators = "".join(f"@{ast.get_source_segment(source, d)}\n" for d in node.decorator_list)
    names = ", ".join(arg.arg for arg in node.args.args)
    lines.append(
        f"\n\n{decorators}def project_one({names}):\n"
        f"    mx, my, u, v, valid, visible = _project_one_before({names})\n"
        "    return mx, my, 2.0 * u, v, valid, visible\n"
    )
    path.write_text("".join(lines), encoding="utf-8")
    return path


def _files(folder: Path) -> dict[str, tuple[int, int]]:
    return {
        str(path.relative_to(folder)): (path.stat().st_mtime_ns, path.stat().st_size)
        for path in folder.rglob("*")
        if path.is_file()
    }


@pytest.mark.slow
def test_an_edited_inlined_helper_is_compiled_again(tmp_path: Path) -> None:
    root = tmp_path / "src"
    package = root / "omniservo"
    shutil.copytree(Path(omniservo.__file__).parent, package, ignore=shutil.ignore_patterns("__pycache__"))
    cache_home = tmp_path / "cache"

    before = _run(root, cache_home)
    assert Path(before["package"]).parent == package
    edited = _double_pixel_u(package)
    after = _run(root, cache_home)

    # Both folders hang off the same user cache root; only the source hash differs.
    first, second = Path(before["cache_dir"]), Path(after["cache_dir"])
    assert first.parent == second.parent == cache_home / "omniservo"
    assert first != second
    # The edit reached the kernels that inline the helper from another module.
    assert after["error_norm"][0] != pytest.approx(before["error_norm"][0], rel=1e-3), edited
    assert after["final_pose"] != pytest.approx(before["final_pose"], rel=1e-6)

    # A third run of unchanged sources loads the kernels: same folder, nothing rewritten.
    files = _files(second)
    assert files, "the second run cached no kernel"
    again = _run(root, cache_home)
    assert Path(again["cache_dir"]) == second
    assert _files(second) == files
    assert again["error_norm"] == after["error_norm"]
    assert again["seconds"] < after["seconds"]


# ----------------------------------------------------------------------------- folder choice
def _package(root: Path) -> Path:
    (root / "sub").mkdir(parents=True)
    (root / "__init__.py").write_text("x = 1\n")
    (root / "sub" / "kernels.py").write_text("y = 2\n")
    return root


def test_the_package_points_numba_at_its_source_hash_folder() -> None:
    folder = _cache.configure_kernel_cache()
    assert folder is not None
    assert str(folder) == numba.config.CACHE_DIR
    assert len(folder.name) == _cache.HASH_DIGITS and folder.is_dir()


def test_the_hash_follows_the_python_sources_only(tmp_path: Path) -> None:
    package = _package(tmp_path / "pkg")
    first = _cache.source_hash(package)
    assert first == _cache.source_hash(package)
    (package / "data.toml").write_text("z = 3\n")
    (package / "sub" / "__pycache__").mkdir()
    (package / "sub" / "__pycache__" / "kernels.cpython-311.pyc").write_bytes(b"\0")
    assert _cache.source_hash(package) == first
    (package / "sub" / "kernels.py").write_text("y = 3\n")
    assert _cache.source_hash(package) != first


def test_roots_in_order_of_preference(tmp_path: Path) -> None:
    user = str(tmp_path / "numba")
    assert _cache.cache_roots({"NUMBA_CACHE_DIR": user, "XDG_CACHE_HOME": "/xdg"})[0] == Path(
        user, "omniservo"
    )
    assert _cache.cache_roots({"XDG_CACHE_HOME": "/xdg"})[0] == Path("/xdg/omniservo")
    default = Path.home() / ".cache" / "omniservo"
    assert _cache.cache_roots({"XDG_CACHE_HOME": "relative/path"})[0] == default
    assert _cache.cache_roots({})[0] == default


def test_a_user_numba_cache_dir_gets_a_hashed_subfolder(tmp_path: Path) -> None:
    package = _package(tmp_path / "pkg")
    folder = _cache.kernel_cache_folder({"NUMBA_CACHE_DIR": str(tmp_path / "numba")}, package)
    assert folder == tmp_path / "numba" / "omniservo" / _cache.source_hash(package)
    assert folder.is_dir()


def test_an_unwritable_root_falls_back_to_the_temporary_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    package = _package(tmp_path / "pkg")
    blocked = tmp_path / "a-file"
    blocked.write_text("")
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    folder = _cache.kernel_cache_folder({"XDG_CACHE_HOME": str(blocked)}, package)
    assert folder is not None and folder.is_dir()
    assert folder.parent.parent == tmp_path / "tmp"
    assert folder.name == _cache.source_hash(package)

    monkeypatch.setattr(tempfile, "tempdir", str(blocked))
    assert _cache.kernel_cache_folder({"XDG_CACHE_HOME": str(blocked)}, package) is None


def test_no_writable_folder_warns_and_leaves_numba_as_it_was(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(_cache, "_configured", None)
    monkeypatch.setattr(_cache, "kernel_cache_folder", lambda: None)
    before = numba.config.CACHE_DIR
    with pytest.warns(UserWarning, match="no writable folder"):
        assert _cache.configure_kernel_cache() is None
    assert before == numba.config.CACHE_DIR


def test_prune_keeps_the_most_recent_hash_folders_and_nothing_else(tmp_path: Path) -> None:
    names = [f"{i:016x}" for i in range(6)]
    for age, name in enumerate(names):  # names[0] is the oldest
        (tmp_path / name).mkdir()
        os.utime(tmp_path / name, (1e9 + age, 1e9 + age))
    (tmp_path / "not-a-hash").mkdir()
    (tmp_path / ("f" * 16)).write_text("a file named like a hash")
    current = names[0]
    removed = _cache.prune(tmp_path, current, keep=4)
    assert sorted(removed) == [tmp_path / names[1], tmp_path / names[2]]
    left = sorted(path.name for path in tmp_path.iterdir())
    assert left == sorted([current, *names[3:], "not-a-hash", "f" * 16])
    assert _cache.prune(tmp_path / "missing", current) == []


def test_serial_and_threaded_builds_have_their_own_cache_entries() -> None:
    """Numba names a cached kernel by its qualified name and line and keys it by signature, not
    by its options: if the two builds of a batch kernel shared a name, whichever was cached
    first would be loaded for both and the threaded build would run the serial code, on one
    thread (as it did before the builds were told apart)."""
    from omniservo import _batch
    from omniservo.geometry import _integrate_kernel
    from omniservo.sim.fused.points import _run_kernel

    cells = (c.cell_contents for c in _integrate_kernel.__closure__)
    builds = dict(zip(_integrate_kernel.__code__.co_freevars, cells, strict=True))
    serial, threaded = builds["serial"], builds["threaded"]
    assert not serial.targetoptions.get("parallel") and threaded.targetoptions.get("parallel")
    names = {b._cache._cache_file._index_name for b in (serial, threaded)}
    assert len(names) == 2, names
    # a run kernel has the threaded build only, under its twin's name
    (only,) = (c.cell_contents for c in _run_kernel.__closure__)
    assert only.targetoptions.get("parallel")
    assert only._cache._cache_file._index_name.startswith("points._run_kernel__threaded")
    assert _batch.batch_kernel.__doc__
