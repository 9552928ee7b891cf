"""Shipped compiled kernels: numba's cache of payloadstl's kernels, built ahead of time.

A fresh install would otherwise compile about 36 numba kernels on its first flight (40-60 s
here; numba lowers about a second of Python per kernel, whatever its size). The package ships
that compile's result instead: ``_prebuilt/kernels.tar.xz`` holds numba's own cache files
(``*.nbi`` index, ``*.nbc`` data) of every kernel a set of warm-up flights compiled, and
``_prebuilt/manifest.json`` says what they were built for. On import, :func:`prepare` puts
the files where numba looks for them (the module's ``__pycache__``, or ``NUMBA_CACHE_DIR``),
once; numba then loads them as it loads any cache of its own, and checks them as it checks
its own: a kernel whose source changed since the build (numba keys its index by the
source's SHA-256 and the function's bytecode), or another numba, Python or CPU target,
simply compiles as before. Nothing here replaces a compiled kernel with anything but what
numba itself wrote.

The files are built for numba's portable CPU target (``NUMBA_CPU_NAME=generic``, no ISA
extensions): :func:`prepare` selects that target for the process when the shipped files fit
the installed numba and Python and ``NUMBA_CPU_NAME`` is not set (by you or by an earlier
import of numba). Set ``PAYLOADSTL_PREBUILT=0`` to compile for the host instead (numba's
default). ``make prebuilt`` (:func:`build`) rebuilds the files; ``tests/test_prebuilt.py``
fails while they are older than a kernel's source.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

#: where the shipped files live, beside this module
HERE = Path(__file__).resolve().parent
DIR = HERE / "_prebuilt"
MANIFEST = DIR / "manifest.json"
ARCHIVE = DIR / "kernels.tar.xz"
#: numba's portable CPU target: the files run on any x86-64
CPU_NAME = "generic"
#: the warm-up flights :func:`build` compiles the kernels with (CLI argument lists)
WARMUP: tuple[tuple[str, ...], ...] = (
    ("run", "delivery", "--no-figures"),
    ("run", "delivery", "--backend", "analytic"),
    ("run", "obstacle-on-path", "--no-figures"),
    ("run", "obstacle-on-path", "--backend", "analytic", "--no-figures"),
    ("run", "delivery-guarantee", "--no-figures"),
    ("run", "box-walls", "--backend", "analytic", "--no-figures"),
    ("run", "toy-full", "--backend", "analytic", "--no-figures"),
)
#: and ``payloadstl monitor`` on a short CSV (its block kernel, ``flat_run``): (spec, input)
MONITOR_WARMUP = ("always[0:1](x <= 1)", "t,x\n0,0\n0.02,0.1\n0.04,0.2\n")


@dataclass(frozen=True)
class Manifest:
    """What the shipped files were built for.

    Attributes
    ----------
    numba, python : str
        numba's version and the Python tag (``"py311"``) of the build; the files are used
        only with exactly these.
    cpu : str
        numba's CPU target name of the build (``"generic"``).
    machine, system : str
        ``platform.machine()`` and ``platform.system()`` of the build (``"x86_64"``,
        ``"Linux"``).
    sources : dict
        Each kernel module's path below the package (``"sim/kernels.py"``) to the SHA-256 of
        its source at the build, and the cache files of that module (names as numba writes
        them in its ``__pycache__``).
    """

    numba: str
    python: str
    cpu: str
    machine: str
    system: str
    sources: tuple[tuple[str, str, tuple[str, ...]], ...]

    @classmethod
    def read(cls, path: Path = MANIFEST) -> Manifest:
        d = json.loads(path.read_text())
        return cls(
            numba=str(d["numba"]),
            python=str(d["python"]),
            cpu=str(d["cpu"]),
            machine=str(d["machine"]),
            system=str(d["system"]),
            sources=tuple(
                (str(m), str(s["sha256"]), tuple(s["files"])) for m, s in sorted(d["sources"].items())
            ),
        )

    def write(self, path: Path = MANIFEST) -> None:
        d = {
            "numba": self.numba,
            "python": self.python,
            "cpu": self.cpu,
            "machine": self.machine,
            "system": self.system,
            "sources": {m: {"sha256": sha, "files": list(files)} for m, sha, files in self.sources},
        }
        path.write_text(json.dumps(d, indent=1, sort_keys=True) + "\n")


@dataclass(frozen=True)
class Prepared:
    """What :func:`prepare` did in this process.

    Attributes
    ----------
    used : bool
        The shipped files fit this install and the process compiles for their CPU target.
    reason : str
        Why not, when not used ("" when used).
    installed : int
        Cache files written this time (0 once they are in place).
    stale : tuple of str
        Kernel modules whose source differs from the build's (their files are not installed:
        those kernels compile on first use).
    """

    used: bool
    reason: str = ""
    installed: int = 0
    stale: tuple[str, ...] = ()


_PREPARED: list[Prepared] = []


def python_tag() -> str:
    """The tag numba puts in its cache file names (``py311``)."""
    return f"py{sys.version_info[0]}{sys.version_info[1]}{getattr(sys, 'abiflags', '')}"


def source_sha256(module: str, here: Path = HERE) -> str:
    """SHA-256 (hex) of a kernel module's source, ``module`` relative to the package at ``here``."""
    return hashlib.sha256((here / module).read_bytes()).hexdigest()


def _numba_version() -> str | None:
    """The installed numba's version, without importing numba (its config would be read) and
    cheaply (``importlib.metadata`` costs about 50 ms of import): the ``numba-*.dist-info``
    beside the package, else ``importlib.metadata``."""
    import importlib.util

    spec = importlib.util.find_spec("numba")
    if spec is None or spec.origin is None:
        return None
    site = Path(spec.origin).parent.parent
    found = sorted(site.glob("numba-*.dist-info"))
    if len(found) == 1:
        return found[0].name[len("numba-") : -len(".dist-info")]
    from importlib import metadata

    try:
        return metadata.version("numba")
    except metadata.PackageNotFoundError:
        return None


def _fits(manifest: Manifest) -> str:
    """Why the shipped files cannot be used here ("" when they can)."""
    import platform

    if os.environ.get("PAYLOADSTL_PREBUILT", "1") == "0":
        return "PAYLOADSTL_PREBUILT=0"
    version = _numba_version()
    if version is None:
        return "numba is not installed"
    if version != manifest.numba:
        return f"built for numba {manifest.numba}, numba {version} is installed"
    if python_tag() != manifest.python:
        return f"built for {manifest.python}, this is {python_tag()}"
    here = f"{platform.machine()} {platform.system()}"
    if here != f"{manifest.machine} {manifest.system}":
        return f"built for {manifest.machine} {manifest.system}, this is {here}"
    if os.environ.get("NUMBA_CACHE_LOCATOR_CLASSES"):
        return "NUMBA_CACHE_LOCATOR_CLASSES is set"
    cpu = os.environ.get("NUMBA_CPU_NAME")
    if cpu is not None and cpu != manifest.cpu:
        return f"NUMBA_CPU_NAME={cpu} (the files are built for {manifest.cpu})"
    if os.environ.get("NUMBA_CPU_FEATURES"):
        return "NUMBA_CPU_FEATURES is set (the files are built with none)"
    if cpu is None and "numba" in sys.modules:
        return "numba was imported before payloadstl with the host's CPU target"
    return ""


def cache_dir(module_file: Path) -> Path | None:
    """The directory numba reads a module's cache from, in numba's locator order for a source
    file: ``NUMBA_CACHE_DIR`` if set, the module's own ``__pycache__`` if writable, else the
    user-wide cache (``$XDG_CACHE_HOME/numba`` or ``~/.cache/numba`` on Linux); None when no
    directory can be written (the kernels compile, and numba does not cache them either)."""
    root = os.environ.get("NUMBA_CACHE_DIR")
    src = module_file.resolve().parent
    if root:
        return _user_cache_subdir(Path(root), src)
    here = src / "__pycache__"
    if _writable(here):
        return here
    if sys.platform.startswith("linux"):  # numba's UserWideCacheLocator (appdirs' user cache)
        try:
            base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache").expanduser()
        except (RuntimeError, KeyError):  # no home directory to find
            return None
        wide = _user_cache_subdir(base / "numba", src)
        return wide if _writable(wide) else None
    return None


def _writable(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(path, os.W_OK)


def _user_cache_subdir(root: Path, src: Path) -> Path:
    """numba's ``UserProvidedCacheLocator`` layout: ``<root>/<dir name>_<sha1 of the dir path>``."""
    return root / f"{src.name}_{hashlib.sha1(str(src).encode()).hexdigest()}"


def prepare() -> Prepared:
    """Select the shipped files' CPU target and put the files where numba reads them, once
    per process (idempotent; cheap once they are in place: a few ``stat`` calls).

    A file already there is never overwritten (numba's own, or an earlier install); the
    files go in by an atomic rename, so processes preparing at once do not corrupt them.
    """
    if _PREPARED:
        return _PREPARED[0]
    try:
        result = _prepare()
    except OSError as exc:  # an unreadable source or cache directory: numba compiles as before
        result = Prepared(False, f"cannot read or write the shipped kernels: {exc}")
    _PREPARED.append(result)
    return result


def _prepare(here: Path = HERE, directory: Path = DIR) -> Prepared:
    """:func:`prepare` for the package at ``here`` and its files in ``directory``."""
    manifest_path, archive = directory / MANIFEST.name, directory / ARCHIVE.name
    if not manifest_path.is_file() or not archive.is_file():
        return Prepared(False, "no shipped kernels in this install")
    try:
        manifest = Manifest.read(manifest_path)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return Prepared(False, f"unreadable {manifest_path.name}: {exc}")
    why = _fits(manifest)
    if why:
        return Prepared(False, why)
    os.environ["NUMBA_CPU_NAME"] = manifest.cpu  # before numba is imported: its config reads it once
    wanted: dict[str, Path] = {}
    stale = []
    for module, sha, files in manifest.sources:
        source = here / module
        if not source.is_file() or source_sha256(module, here) != sha:
            stale.append(module)
            continue
        dest = cache_dir(source)
        if dest is None:
            continue
        for name in files:
            if Path(name).name != name or not name.startswith(Path(module).stem + "."):
                return Prepared(False, f"{manifest_path.name} names a file {name!r} outside {module}'s cache")
            if not (dest / name).exists():
                wanted[f"{module}/{name}"] = dest / name
    installed = _extract(archive, wanted) if wanted else 0
    return Prepared(True, "", installed, tuple(stale))


def _extract(archive: Path, wanted: dict[str, Path]) -> int:
    """Write the archive's members named in ``wanted`` (member -> destination); the count."""
    import tarfile

    n = 0
    try:
        with tarfile.open(archive, "r:xz") as tar:
            for member in tar.getmembers():
                dest = wanted.get(member.name)
                if dest is None or not member.isfile():
                    continue
                f = tar.extractfile(member)
                if f is None:
                    continue
                dest.parent.mkdir(parents=True, exist_ok=True)
                tmp = dest.with_name(f".{dest.name}.{os.getpid()}.tmp")
                tmp.write_bytes(f.read())
                os.replace(tmp, dest)
                n += 1
    except (OSError, tarfile.TarError):
        return n  # what is not in place compiles on first use
    return n


# ---------------------------------------------------------------------------- building


def build(out: Path = DIR, warmup: tuple[tuple[str, ...], ...] = WARMUP) -> Manifest:
    """Compile the kernels for :data:`CPU_NAME` by flying ``warmup`` (and running the monitor
    on :data:`MONITOR_WARMUP`) in fresh processes with an empty cache, and write the cache
    files and their manifest to ``out`` (``make prebuilt``; takes a few minutes: it is the
    compile the shipped files save).

    Raises
    ------
    RuntimeError
        When a warm-up flight fails (its output is in the message).
    """
    import io
    import platform
    import subprocess
    import tarfile
    import tempfile

    with tempfile.TemporaryDirectory(prefix="payloadstl-prebuilt-") as tmp:
        cache = Path(tmp) / "cache"
        env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "NUMBA_CPU_NAME": CPU_NAME}
        env["PAYLOADSTL_PREBUILT"] = "0"  # compile, do not load the files being rebuilt
        env.pop("NUMBA_CPU_FEATURES", None)
        for k, args in enumerate(warmup):
            cmd = [sys.executable, "-m", "payloadstl", *args, "--out", str(Path(tmp) / f"run{k}"), "--quiet"]
            done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
            if done.returncode != 0:
                what = " ".join(args)
                raise RuntimeError(f"warm-up flight {what} exited {done.returncode}:\n{done.stderr[-2000:]}")
        spec, rows = MONITOR_WARMUP
        cmd = [sys.executable, "-m", "payloadstl", "monitor", "--spec", spec]
        done = subprocess.run(cmd, env=env, input=rows, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            raise RuntimeError(f"warm-up monitor exited {done.returncode}:\n{done.stderr[-2000:]}")
        sources = []
        buf = io.BytesIO()
        with tarfile.open(fileobj=buf, mode="w:xz") as tar:
            for module_file in sorted(HERE.rglob("*.py")):
                sub = _user_cache_subdir(cache, module_file.parent)
                found = sub.glob(module_file.stem + ".*")
                files = sorted(p.name for p in found if p.suffix in (".nbi", ".nbc"))
                if not files:
                    continue
                module = module_file.relative_to(HERE).as_posix()
                for name in files:
                    data = (sub / name).read_bytes()
                    info = tarfile.TarInfo(f"{module}/{name}")
                    info.size = len(data)
                    info.mode = 0o644
                    tar.addfile(info, io.BytesIO(data))
                sources.append((module, source_sha256(module), tuple(files)))
    out.mkdir(parents=True, exist_ok=True)
    (out / ARCHIVE.name).write_bytes(buf.getvalue())
    version = _numba_version() or "none"
    machine = (platform.machine(), platform.system())
    manifest = Manifest(version, python_tag(), CPU_NAME, *machine, tuple(sources))
    manifest.write(out / MANIFEST.name)
    return manifest


def main(argv: list[str] | None = None) -> int:
    """Rebuild the shipped files (``make prebuilt``)."""
    manifest = build()
    n = sum(len(files) for _, _, files in manifest.sources)
    sys.stdout.write(
        f"{n} cache files of {len(manifest.sources)} kernel modules for numba {manifest.numba}, "
        f"{manifest.python}, cpu {manifest.cpu}: {ARCHIVE} ({ARCHIVE.stat().st_size / 1e6:.1f} MB)\n"
    )
    return 0
