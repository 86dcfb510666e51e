"""The on-disk cache of compiled kernels never runs a kernel built from older sources.

The end-to-end check: a copy of the package runs a short simulation in a fresh interpreter;
then a module its kernels do not use is edited (nothing may be compiled again), then
``project_one`` (a helper that the kernels of other modules inline) is edited in the copy so
that it doubles the pixel abscissa, and the simulation runs again. The runs share one user
cache root, so only the hash of the sources a kernel is built from can tell their kernels
apart. ``tests/test_kernel_sources.py`` checks that analysis on small packages; the other tests
here check the choice of the folder, the fallbacks and the pruning directly.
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

# A few iterations of point IBVS (the fused point loop) and of a camera-rig scenario (the fused
# Plücker loop and the rig's observation kernel in cameras/rig.py): both inline project_one from
# cameras/unified.py, neither uses the invariants scheme.
SCENARIOS = ("ibvs-perspective", "comport-nonoverlapping-stereo")
RUN = f"""
import json, time
t0 = time.perf_counter()
import omniservo
out = {{"package": omniservo.__file__}}
for name in {SCENARIOS!r}:
    r = omniservo.simulate(omniservo.load_scenario(name, ["simulation.iterations=5"]))
    out[name] = {{"error_norm": r.error_norm[0].tolist(), "final_pose": r.final_pose[0].tolist()}}
out["seconds"] = time.perf_counter() - t0
print(json.dumps(out))
"""


def _run(package_root: Path, cache_home: Path) -> dict:
    env = {key: value for key, value in os.environ.items() if not key.startswith("NUMBA_")}
    env.update(PYTHONPATH=str(package_root), XDG_CACHE_HOME=str(cache_home))
    done = subprocess.run(
        [sys.executable, "-c", RUN], env=env, capture_output=True, text=True, timeout=900, check=False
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
        "the rig scenario should run a kernel of cameras/rig.py that inlines project_one from another module"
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


def _kernel_files(root: Path) -> dict[str, tuple[int, int]]:
    """Every compiled kernel's index and data files under ``root``: (mtime, size) by path."""
    return {
        str(path.relative_to(root)): (path.stat().st_mtime_ns, path.stat().st_size)
        for path in root.rglob("*")
        if path.is_file() and path.suffix in (".nbi", ".nbc")
    }


@pytest.mark.slow
def test_an_edit_recompiles_exactly_the_kernels_built_from_the_edited_file(tmp_path: Path) -> None:
    root = tmp_path / "src"
    package = root / "omniservo"
    shutil.copytree(Path(omniservo.__file__).parent, package, ignore=shutil.ignore_patterns("__pycache__"))
    cache_home = tmp_path / "cache"
    kernels = cache_home / "omniservo"

    before = _run(root, cache_home)
    assert Path(before["package"]).parent == package
    cold = _kernel_files(kernels)
    for module in ("sim.fused.points", "sim.fused.plucker", "cameras.rig"):
        assert any(name.startswith(f"{module}/") for name in cold), (module, sorted(cold))

    # An edit to a module these kernels do not use (the invariants scheme): every kernel of the
    # IBVS and rig runs loads from the cache, nothing is compiled or rewritten, same numbers.
    invariants = package / "features" / "invariants.py"
    invariants.write_text(invariants.read_text(encoding="utf-8") + "\n# edited\n", encoding="utf-8")
    unrelated = _run(root, cache_home)
    assert _kernel_files(kernels) == cold
    for name in SCENARIOS:
        assert unrelated[name] == before[name]

    # An edit to a helper that both loops inline from another module: their kernels are compiled
    # again, in folders of their own, and the edit reaches the results.
    edited = _double_pixel_u(package)
    after = _run(root, cache_home)
    for name in SCENARIOS:
        assert after[name]["final_pose"] != pytest.approx(before[name]["final_pose"], rel=1e-6), (
            name,
            edited,
        )
    recompiled = _kernel_files(kernels)
    new = {name.split("/")[0] for name in set(recompiled) - set(cold)}
    assert {"sim.fused.points", "sim.fused.plucker", "cameras.rig"} <= new, sorted(new)
    assert all(recompiled[name] == stamp for name, stamp in cold.items()), "an older build was overwritten"

    # A run of unchanged sources loads the kernels: nothing rewritten.
    again = _run(root, cache_home)
    assert _kernel_files(kernels) == recompiled
    for name in SCENARIOS:
        assert again[name] == after[name]


# ----------------------------------------------------------------------------- folder choice
def test_the_package_places_its_kernels_by_their_sources() -> None:
    from omniservo.sim.fused.plucker import _run_kernel

    root = _cache.configure_kernel_cache()
    assert root is not None and root.is_dir()
    assert _cache.PackageKernelLocator in numba.core.caching.CacheImpl._locator_classes
    (build,) = (c.cell_contents for c in _run_kernel.__closure__)
    folder = Path(build._cache._cache_path)
    assert folder.parent.parent == root / "sim.fused.plucker"
    assert folder.parent.name == "_run_kernel__threaded"
    assert len(folder.name) == _cache.HASH_DIGITS


def test_roots_in_order_of_preference(tmp_path: Path) -> None:
    user = str(tmp_path / "numba")
    assert _cache.cache_roots({"NUMBA_CACHE_DIR": user, "XDG_CACHE_HOME": "/xdg"})[0] == Path(
        user, "omniservo"
    )
    assert _cache.cache_roots({"XDG_CACHE_HOME": "/xdg"})[0] == Path("/xdg/omniservo")
    default = Path.home() / ".cache" / "omniservo"
    assert _cache.cache_roots({"XDG_CACHE_HOME": "relative/path"})[0] == default
    assert _cache.cache_roots({})[0] == default


def test_a_kernel_folder_is_named_by_module_kernel_and_hash(tmp_path: Path) -> None:
    folder = _cache.kernel_folder(tmp_path, "sim/fused/points.py", "_run_kernel__threaded", "ab" * 32)
    assert folder == tmp_path / "sim.fused.points" / "_run_kernel__threaded" / ("ab" * 8)
    assert folder.is_dir()
    nested = _cache.kernel_folder(tmp_path, "sweeps/__init__.py", "make.<locals>.k", "cd" * 32)
    assert nested == tmp_path / "sweeps" / "make._locals_.k" / ("cd" * 8)


def test_an_unwritable_root_falls_back_to_the_temporary_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    blocked = tmp_path / "a-file"
    blocked.write_text("")
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    root = _cache.writable_root({"XDG_CACHE_HOME": str(blocked)})
    assert root is not None and root.is_dir()
    assert root.parent == tmp_path / "tmp"

    monkeypatch.setattr(tempfile, "tempdir", str(blocked))
    assert _cache.writable_root({"XDG_CACHE_HOME": str(blocked)}) is None


def test_no_writable_folder_warns_and_leaves_numba_as_it_was(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(_cache, "_configured", False)
    monkeypatch.setattr(_cache, "_root", None)
    monkeypatch.setattr(_cache, "writable_root", lambda environ: None)
    locators = list(numba.core.caching.CacheImpl._locator_classes)
    others = [locator for locator in locators if locator is not _cache.PackageKernelLocator]
    monkeypatch.setattr(numba.core.caching.CacheImpl, "_locator_classes", others)
    with pytest.warns(UserWarning, match="no writable folder"):
        assert _cache.configure_kernel_cache() is None
    assert _cache.PackageKernelLocator not in numba.core.caching.CacheImpl._locator_classes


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
