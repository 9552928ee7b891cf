"""The shipped compiled kernels (payloadstl.prebuilt): current, loaded by numba, honest when not."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from payloadstl import prebuilt

MANIFEST = prebuilt.Manifest.read()
REBUILD = (
    "the shipped kernels are older than the source: run `make prebuilt` and commit src/payloadstl/_prebuilt"
)


def _kernel_modules() -> set[str]:
    """Modules below the package that cache a numba kernel (``cache=True``)."""
    out = set()
    for f in prebuilt.HERE.rglob("*.py"):
        if re.search(r"njit\([^)]*cache=True", f.read_text()):
            out.add(f.relative_to(prebuilt.HERE).as_posix())
    return out


def test_the_shipped_kernels_are_built_from_the_current_sources() -> None:
    built = {module: sha for module, sha, _ in MANIFEST.sources}
    for module, sha in built.items():
        assert prebuilt.source_sha256(module) == sha, f"{module}: {REBUILD}"
    missing = _kernel_modules() - set(built)
    assert not missing, f"kernel modules without shipped files {sorted(missing)}: {REBUILD}"
    for module, _, files in MANIFEST.sources:  # index and data of every kernel, for this Python
        assert any(f.endswith(".nbi") for f in files) and any(f.endswith(".nbc") for f in files), module
        assert all(f".{MANIFEST.python}." in f for f in files), module
    assert MANIFEST.cpu == "generic"  # portable: any x86-64, not the build machine's CPU


def _fits_here() -> str:
    if prebuilt._numba_version() != MANIFEST.numba:
        return f"the shipped kernels are for numba {MANIFEST.numba}, {prebuilt._numba_version()} is installed"
    if prebuilt.python_tag() != MANIFEST.python:
        return f"the shipped kernels are for {MANIFEST.python}"
    return ""


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["mujoco", "analytic"])
def test_a_fresh_install_flies_the_delivery_without_compiling_a_kernel(tmp_path: Path, backend: str) -> None:
    """A fresh process with an empty numba cache: payloadstl puts the shipped files in place and
    the delivery flies with zero numba compiles (numba's own compile events counted), the
    flight the same as one compiled in the process."""
    why = _fits_here()
    if why:
        pytest.skip(why)
    if backend == "mujoco":
        pytest.importorskip("mujoco")
    code = (
        "import json, sys\n"
        "import payloadstl\n"
        "from numba.core import event\n"
        "compiled = []\n"
        "class L(event.Listener):\n"
        "    def on_start(self, ev): compiled.append(ev.data['dispatcher'].py_func.__qualname__)\n"
        "    def on_end(self, ev): pass\n"
        "event.register('numba:compile', L())\n"
        "from payloadstl.scenario import load_scenario\nfrom payloadstl.flight import fly\n"
        f"f = fly(load_scenario('delivery', ['backend.name={backend}', 'duration=3']))\n"
        "p = payloadstl.PREBUILT\n"
        "print(json.dumps({'used': p.used, 'reason': p.reason, 'installed': p.installed,\n"
        "                  'compiled': compiled, 'x': f.trace['x'][-1], 'status': f.status.value}))\n"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "cache")
    env.pop("PAYLOADSTL_PREBUILT", None)
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["used"], out["reason"]
    assert out["installed"] > 0
    assert out["compiled"] == [], f"compiled in a fresh install: {out['compiled']}"
    assert (tmp_path / "cache").is_dir()
    # the same flight here (kernels compiled or loaded by this process) ends in the same state
    from payloadstl.flight import fly
    from payloadstl.scenario import load_scenario

    f = fly(load_scenario("delivery", [f"backend.name={backend}", "duration=3"]))
    assert out["status"] == f.status.value
    assert out["x"] == float(f.trace["x"][-1])


@pytest.mark.slow
def test_a_fresh_install_monitors_without_compiling_a_kernel(tmp_path: Path) -> None:
    """payloadstl monitor's first use in a fresh install (empty cache): no numba compile."""
    why = _fits_here()
    if why:
        pytest.skip(why)
    code = (
        "import sys\n"
        "import payloadstl\n"
        "from numba.core import event\n"
        "compiled = []\n"
        "class L(event.Listener):\n"
        "    def on_start(self, ev): compiled.append(ev.data['dispatcher'].py_func.__qualname__)\n"
        "    def on_end(self, ev): pass\n"
        "event.register('numba:compile', L())\n"
        "from payloadstl.cli import main\n"
        "rc = main(['monitor', '--spec', 'eventually[0:1](x >= 0.3) and always[0:2](y <= 1)'])\n"
        "print('compiled', compiled, 'rc', rc, file=sys.stderr)\n"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "cache")
    env.pop("PAYLOADSTL_PREBUILT", None)
    rows = "t,x,y\n" + "".join(f"{0.02 * k:.2f},{0.01 * k:.2f},0\n" for k in range(120))
    done = subprocess.run(
        [sys.executable, "-c", code], env=env, input=rows, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "satisfied" in done.stdout
    assert done.stderr.strip().splitlines()[-1] == "compiled [] rc 0", done.stderr[-3000:]


def _package_copy(tmp_path: Path) -> tuple[Path, Path]:
    """The kernel modules and the shipped files copied below tmp_path: (here, directory)."""
    here = tmp_path / "pkg"
    for module, _, _ in MANIFEST.sources:
        (here / module).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(prebuilt.HERE / module, here / module)
    directory = tmp_path / "pkg" / "_prebuilt"
    shutil.copytree(prebuilt.DIR, directory)
    return here, directory


def test_prepare_installs_once_never_overwrites_and_skips_a_changed_source(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    why = _fits_here()
    if why:
        pytest.skip(why)
    here, directory = _package_copy(tmp_path)
    cache = tmp_path / "cache"
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(cache))
    monkeypatch.setenv("NUMBA_CPU_NAME", MANIFEST.cpu)
    changed, _, changed_files = MANIFEST.sources[0]
    with open(here / changed, "a") as f:
        f.write("\n# an edit\n")
    first = prebuilt._prepare(here, directory)
    assert first.used and first.stale == (changed,)
    expected = sum(len(files) for m, _, files in MANIFEST.sources if m != changed)
    assert first.installed == expected
    dest = prebuilt.cache_dir(here / changed)
    assert dest is not None and not any((dest / n).exists() for n in changed_files)  # numba compiles those
    # numba's layout: the index of a kernel of another module where numba's locator looks
    other, _, other_files = MANIFEST.sources[1]
    loc = cache / f"{(here / other).parent.name}_"
    assert any(p.name.startswith(loc.name) for p in cache.iterdir())
    target = prebuilt.cache_dir(here / other)
    assert target is not None
    kept = target / other_files[0]
    kept.write_bytes(b"numba's own")
    again = prebuilt._prepare(here, directory)
    assert again.installed == 0  # in place: nothing written
    assert kept.read_bytes() == b"numba's own"  # never overwritten
    assert not list(target.glob(".*.tmp"))


def test_prepare_says_why_the_shipped_kernels_are_not_used(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    here, directory = _package_copy(tmp_path)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("PAYLOADSTL_PREBUILT", "0")
    off = prebuilt._prepare(here, directory)
    assert not off.used and off.reason == "PAYLOADSTL_PREBUILT=0" and off.installed == 0
    monkeypatch.delenv("PAYLOADSTL_PREBUILT")
    monkeypatch.setenv("NUMBA_CPU_NAME", "znver3")
    host = prebuilt._prepare(here, directory)
    assert not host.used and "NUMBA_CPU_NAME=znver3" in host.reason
    monkeypatch.setenv("NUMBA_CPU_NAME", MANIFEST.cpu)
    monkeypatch.setattr(prebuilt, "_numba_version", lambda: "0.1.0")
    other = prebuilt._prepare(here, directory)
    assert not other.used and f"numba {MANIFEST.numba}" in other.reason and "0.1.0" in other.reason
    monkeypatch.setattr(prebuilt, "_numba_version", lambda: MANIFEST.numba)
    d = json.loads((directory / "manifest.json").read_text())
    module = next(iter(d["sources"]))
    d["sources"][module]["files"].append("../../etc/x.nbi")
    (directory / "manifest.json").write_text(json.dumps(d))
    hostile = prebuilt._prepare(here, directory)
    assert not hostile.used and "outside" in hostile.reason
    (directory / "manifest.json").write_text("{")
    broken = prebuilt._prepare(here, directory)
    assert not broken.used and "unreadable manifest.json" in broken.reason
    (directory / "manifest.json").unlink()
    gone = prebuilt._prepare(here, directory)
    assert not gone.used and gone.reason == "no shipped kernels in this install"
    assert not (tmp_path / "cache").exists()  # nothing written when not used


def test_an_unreadable_install_is_a_reason_not_an_import_error(monkeypatch: pytest.MonkeyPatch) -> None:
    def unreadable() -> prebuilt.Prepared:
        raise PermissionError(13, "Permission denied", "sim/kernels.py")

    monkeypatch.setattr(prebuilt, "_prepare", unreadable)
    monkeypatch.setattr(prebuilt, "_PREPARED", [])
    p = prebuilt.prepare()
    assert not p.used and "Permission denied" in p.reason
    assert prebuilt.prepare() is p  # once per process


def test_this_process_uses_the_shipped_kernels_or_says_why() -> None:
    import payloadstl

    p = payloadstl.PREBUILT
    assert p.used or p.reason
    if p.used:
        assert os.environ["NUMBA_CPU_NAME"] == MANIFEST.cpu


def test_the_cache_directories_are_the_ones_numba_reads(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """prepare mirrors numba's locators (NUMBA_CACHE_DIR, the module's __pycache__, the
    user-wide cache): each path equals the one numba's own locator class gives."""
    numba = pytest.importorskip("numba")
    from numba.core import caching

    module = prebuilt.HERE / "sim" / "kernels.py"

    def probe() -> None:  # numba's locators read the function's first line only
        return None

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "nc"))
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path / "nc"))
    ours = prebuilt.cache_dir(module)
    assert ours == Path(caching.UserProvidedCacheLocator(probe, str(module)).get_cache_path())
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    assert prebuilt.cache_dir(module) == Path(caching.InTreeCacheLocator(probe, str(module)).get_cache_path())
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setattr(prebuilt, "_writable", lambda p: p.name != "__pycache__")  # a read-only install
    wide = prebuilt.cache_dir(module)
    assert wide == Path(caching.UserWideCacheLocator(probe, str(module)).get_cache_path())
    assert str(wide).startswith(str(tmp_path / "xdg"))
