"""C code generation, compilation and a content-addressed cache of shared libraries.

A library is the C that CasADi generates for a set of Functions, plus optional hand-written C
(e.g. the stepping driver), compiled with the system compiler into ``lib<name>.so`` inside
``<cache>/<name>-<hash>/``. The hash covers every input that affects the binary or its description:
the C text, the compiler and its flags, the CasADi version and the manifest, so a stale library
is never loaded.
The key also covers the calling convention's generation (:data:`._abi.ABI_VERSION`) and its
header ``dmech_abi.h``, which every entry holds next to its sources: a library of another
generation is rebuilt, never called.
The manifest records the SHA-256 and size of the library, checked before every load; a corrupt
entry is rebuilt (with a warning). Entries are private (folders 0700, files 0600, whatever the
umask); an entry owned by another user (other than root) or writable by group or others is never
loaded but rebuilt, a cache folder writable by other users is refused, and a verified entry loads
without writing (a read-only cache works). Builds happen in a temporary folder that is renamed
into place (atomic on one file system) under a file lock, so concurrent processes compiling the
same model neither corrupt nor duplicate it. Each stage of a build is logged (``logging`` logger
``dmech``, level INFO). See docs/core_pipeline.md ("Reliability", "The cache's security model").
"""
from __future__ import annotations

import ctypes
import concurrent.futures
import hashlib
import json
import logging
import os
import shutil
import stat
import subprocess
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import casadi as ca
import platformdirs
from filelock import FileLock

from dmech.derive._errors import DmechError
from dmech.solvers._progress import FallbackWarning

from ._abi import ABI_VERSION
from dmech.solvers._files import PRIVATE_FILE, PRIVATE_FOLDER, write_atomic
from ._templates import template_text

__all__ = ["CompileError", "CacheError", "Library", "build_library", "build_sources", "library_sources",
           "open_library", "check_cache_dir",
           "find_compiler", "default_cache_dir", "generate_c", "generate_units", "DEFAULT_CFLAGS", "ABI_HEADER",
           "warn_fallback", "LOG"]

DEFAULT_CFLAGS = ("-O2", "-fPIC", "-shared")

#: The header of the calling convention, written into every cache entry next to the sources.
ABI_HEADER = "dmech_abi.h"

#: Where builds say what they do (INFO: each stage, the size of the C, an estimate of the compile time).
LOG = logging.getLogger("dmech")

#: Bytes of generated C that gcc -O2 compiles per second on one core, for the estimate logged
#: before a build (measured on this project's machine, CPU time: 85-90 kB/s for the 8- and 20-link
#: chains' CasADi code at -O2, 240 kB/s at -O1; an estimate only, other machines differ).
_C_BYTES_PER_SECOND = 9e4


class CompileError(DmechError, RuntimeError):
    """No C compiler (or ``$CC`` names none), the compiler rejected the generated code, or it
    wrote a library that cannot be loaded."""


def default_cache_dir() -> Path:
    """Where compiled libraries are cached: ``$DMECH_CACHE`` if set, else the per-user cache.

    The per-user cache is ``platformdirs.user_cache_dir("dmech")`` (``~/.cache/dmech`` on Linux,
    ``~/Library/Caches/dmech`` on macOS, ``%LOCALAPPDATA%\\dmech\\Cache`` on Windows), so an
    installed package never writes next to its own files.

    Examples
    --------
    >>> import os
    >>> default_cache_dir().name == "dmech" or "DMECH_CACHE" in os.environ
    True
    """
    env = os.environ.get("DMECH_CACHE")
    if env:
        return Path(env).expanduser()
    return Path(platformdirs.user_cache_dir("dmech", appauthor=False))


def find_compiler() -> str | None:
    """The C compiler to use: ``$CC`` if set, else ``cc``, else ``gcc``; None if there is none.

    Raises
    ------
    CompileError
        If ``$CC`` is set but names no executable (it is not silently replaced by ``cc``).
    """
    env = os.environ.get("CC")
    if env:
        found = shutil.which(env)
        if found is None:
            raise CompileError(f"CC={env!r} is not an executable C compiler (not found on PATH); set CC to an "
                               "installed compiler (one program, e.g. CC=gcc; flags go in cflags=), or unset CC "
                               "to use cc")
        return found
    for cand in ("cc", "gcc"):
        if shutil.which(cand):
            return shutil.which(cand)
    return None


def _compiler_id(cc: str) -> str:
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30).stdout
        return out.splitlines()[0] if out else cc
    except (OSError, subprocess.SubprocessError):
        return cc


def generate_c(functions: Sequence[ca.Function], name: str) -> tuple[str, str]:
    """C source and header text that CasADi generates for ``functions`` (file stem ``name``).

    CasADi writes into a private temporary folder given as the path prefix of ``generate``; the
    working directory of the process is never changed (threads may compile concurrently)."""
    with tempfile.TemporaryDirectory(prefix="dmech-cg-") as tmp:
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": True, "casadi_int": "long long int"})
        for f in functions:
            cg.add(f)
        cg.generate(tmp + os.sep)
        return Path(tmp, f"{name}.c").read_text(), Path(tmp, f"{name}.h").read_text()


def generate_units(functions: Sequence[ca.Function], name: str) -> tuple[dict[str, str], str]:
    """C for ``functions`` as one translation unit per function (file ``<function name>.c``,
    each with its own static helpers), and the header ``<name>.h`` declaring them all.

    Units compile in parallel, and each at its own optimisation level (see :func:`build_sources`):
    a large model's Jacobian is one huge straight-line function whose compile time dominates."""
    units = {}
    for f in functions:
        units[f"{f.name()}.c"] = generate_c([f], f.name())[0]
    return units, generate_c(functions, name)[1]


class CacheError(DmechError, RuntimeError):
    """The compile cache cannot be used safely: writable by other users, or read-only and
    without the entry that is needed."""


@dataclass
class Library:
    """A compiled, loaded library of generated functions.

    Attributes
    ----------
    path : Path
        The shared library.
    folder : Path
        Holds the C sources, the header, ``manifest.json`` and the library.
    manifest : dict
        Includes ``hash`` (of everything that went into the build) and the ``sha256`` and
        ``size`` of the library file, checked before it is loaded.
    """

    path: Path
    folder: Path
    manifest: dict
    _cdll: ctypes.CDLL | None = field(default=None, repr=False)

    @property
    def cdll(self) -> ctypes.CDLL:
        if self._cdll is None:
            self._cdll = ctypes.CDLL(str(self.path))
        return self._cdll

    def external(self, fname: str) -> ca.Function:
        """A generated function loaded back as a CasADi Function."""
        return ca.external(fname, str(self.path))


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _trusted(st: os.stat_result) -> bool:
    """Owned by this user or root (who can replace any file anyway), and writable by no one else."""
    euid = getattr(os, "geteuid", None)
    owner_ok = euid is None or st.st_uid in (euid(), 0)
    return owner_ok and not st.st_mode & 0o022


def _entry_problem(folder: Path, digest: str | None) -> tuple[Library | None, str | None]:
    """(the verified library, None), or (None, why the entry cannot be loaded: "missing", "unsafe: ..."
    or "corrupt")."""
    try:
        st = os.lstat(folder)
    except FileNotFoundError:
        return None, "missing"
    except OSError:
        return None, "corrupt"
    try:
        if not stat.S_ISDIR(st.st_mode) or not _trusted(st):
            return None, f"unsafe: owner uid {st.st_uid}, mode {stat.S_IMODE(st.st_mode):o}"
        mpath = folder / "manifest.json"
        mst = os.lstat(mpath)
        if not stat.S_ISREG(mst.st_mode) or not _trusted(mst):
            return None, f"unsafe: manifest.json has owner uid {mst.st_uid}, mode {stat.S_IMODE(mst.st_mode):o}"
        m = json.loads(mpath.read_text())
        lib = folder / f"lib{m['name']}.so"
        if digest is not None and m.get("hash") != digest:
            return None, "corrupt"
        lst = os.lstat(lib)
        if not stat.S_ISREG(lst.st_mode) or not _trusted(lst):
            return None, f"unsafe: {lib.name} has owner uid {lst.st_uid}, mode {stat.S_IMODE(lst.st_mode):o}"
        if lst.st_size != m.get("size") or _file_sha256(lib) != m.get("sha256"):
            return None, "corrupt"
    except (OSError, ValueError, KeyError, TypeError):
        return None, "corrupt"
    return Library(lib, folder, m), None


def check_cache_dir(root: Path) -> None:
    """Refuse a cache folder that users other than its owner can write to (:class:`CacheError`).

    Whoever can write there can plant a library under a predictable name together with a
    matching manifest, and loading a library runs its code. A folder owned by another user and
    not writable by us (a shared read-only cache) is fine: it is only read."""
    mode = root.stat().st_mode
    if mode & 0o022:
        raise CacheError(
            f"the compile cache {root} is writable by other users (mode {stat.S_IMODE(mode):o}); a library "
            f"planted there would be loaded and run. Make it private (chmod go-w {root}), or pass "
            "directory= / set $DMECH_CACHE to a private folder.")


def open_library(folder: str | Path, digest: str | None) -> Library | None:
    """The library in the cache entry ``folder`` if its manifest has ``digest``, the file's size
    and SHA-256 match the manifest, and the folder, manifest and library are owned by this user
    (or root) and writable by no one else (no symbolic links); None otherwise. Only reads (works on
    a read-only cache)."""
    return _entry_problem(Path(folder), digest)[0]


#: Linking with these makes GCC add crtfastmath.o, whose constructor switches the loading thread's
#: FPU to flush subnormals to zero when the library is loaded: a change to the whole process.
_FAST_MATH_LINK = ("-ffast-math", "-Ofast", "-funsafe-math-optimizations")


def _commands(cc: str, cflags: Sequence[str], sources: Sequence[Path], lib: Path,
              unit_flags: Mapping[str, Sequence[str]] | None = None) -> tuple[list[list[str]], list[str]]:
    """The compiler invocations that build ``lib``: one ``-c`` per source (``cflags``, then the
    source's own ``unit_flags``, which win, e.g. an optimisation level), and the link. The link
    leaves out fast-math flags, so loading the library changes no FPU state."""
    unit_flags = unit_flags or {}
    compile_ = [[cc, *cflags, *unit_flags.get(src.name, ()), "-c", "-o", f"{src}.o", str(src)] for src in sources]
    link = [cc, *[f for f in cflags if f not in _FAST_MATH_LINK], "-o", str(lib),
            *[f"{src}.o" for src in sources], "-lm"]
    return compile_, link


def _cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _run_compiler(cmd: list[str], name: str) -> None:
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True)
    except OSError as e:
        raise CompileError(f"compiling {name} failed: the compiler {cmd[0]} could not be run ({e}); set CC to an "
                           "installed C compiler") from e
    if proc.returncode != 0:
        raise CompileError(f"compiling {name} failed ({' '.join(cmd)}):\n{proc.stderr[-4000:]}")


def _compile_and_link(compile_: list[list[str]], link: list[str], sizes: Sequence[int], name: str) -> None:
    """Run the ``-c`` commands on all cores, largest source first (so the long ones do not end up
    last on one core), then the link."""
    order = sorted(range(len(compile_)), key=lambda i: -sizes[i])
    workers = min(len(compile_), _cores())
    if workers <= 1:
        for i in order:
            _run_compiler(compile_[i], name)
    else:
        with concurrent.futures.ThreadPoolExecutor(workers) as pool:
            for fut in [pool.submit(_run_compiler, compile_[i], name) for i in order]:
                fut.result()
    _run_compiler(link, name)


def _clean_stale_builds(root: Path, max_age: float = 3600.0) -> None:
    """Remove build folders left behind by a process killed mid-compile (older than ``max_age`` s)."""
    now = time.time()
    for p in root.glob(".build-*"):
        try:
            if now - p.stat().st_mtime > max_age:
                shutil.rmtree(p, ignore_errors=True)
        except OSError:
            pass


def build_library(functions: Sequence[ca.Function], name: str, *, extra_sources: dict[str, str] | None = None,
                  manifest: dict | None = None, directory: str | Path | None = None,
                  cflags: Sequence[str] = DEFAULT_CFLAGS, compiler: str | None = None,
                  unit_flags: Mapping[str, Sequence[str]] | None = None) -> Library:
    """Generate C for ``functions`` (+ ``extra_sources``), compile and load it, using the cache.

    A verified entry (its library's size and SHA-256 match its manifest) is loaded without
    writing anything, so a read-only cache works. A missing or corrupt entry is built in a
    temporary folder and renamed into place under a file lock (a corrupt one with a warning).

    Parameters
    ----------
    functions : sequence of casadi.Function
        Their names become the C symbols.
    name : str
        File stem and library name.
    extra_sources : dict of file name to C text, optional
        Compiled into the same library (they may ``#include "<name>.h"`` and ``"dmech_abi.h"``).
    manifest : dict, optional
        Extra entries for ``manifest.json`` (layout, scheme, reference...). They are part of the
        cache key: two models with the same C text but different layouts get their own entries.
    directory : path, optional
        Cache root (default :func:`default_cache_dir`).
    cflags : sequence of str
    compiler : str, optional
        Defaults to :func:`find_compiler`.
    unit_flags : dict of function name to flags, optional
        Given: every function is its own translation unit (:func:`generate_units`), compiled in
        parallel with ``cflags`` followed by its entry here (e.g. ``("-O1",)``); the first
        function's unit is ``<name>.c``. Not given: one ``<name>.c`` for all.

    Raises
    ------
    CompileError
        If there is no compiler (or ``$CC`` names none), compilation fails (the compiler's
        message is included) or the compiler wrote a library that cannot be loaded.
    CacheError
        If the cache folder is writable by other users, cannot be created or written, or is
        read-only without the entry.
    """
    if (compiler or find_compiler()) is None:
        raise CompileError("no C compiler found (looked for $CC, cc, gcc); install gcc, or use "
                           "backend='vm' to run in CasADi's virtual machine without compiling")
    layouts = [_layout(f) for f in functions]
    LOG.info("generating C for %s (%d functions)", name, len(functions))
    tic = time.perf_counter()
    if unit_flags is None:
        source, header = generate_c(functions, name)
        LOG.info("generated %s of C for %s in %.1f s", _megabytes(len(source)), name, time.perf_counter() - tic)
        return build_sources(name, source, header, extra_sources=extra_sources, manifest=manifest,
                             layouts=layouts, directory=directory, cflags=cflags, compiler=compiler)
    units, header = generate_units(functions, name)
    LOG.info("generated %s of C for %s in %.1f s", _megabytes(sum(map(len, units.values()))), name,
             time.perf_counter() - tic)
    files = [f"{f.name()}.c" for f in functions]
    files[0] = f"{name}.c"
    texts = dict(zip(files, units.values()))
    clash = set(texts) & set(extra_sources or {})
    if clash:
        raise ValueError(f"extra_sources {sorted(clash)} have the names of generated units")
    per_file = {fn: tuple(unit_flags.get(f.name(), ())) for fn, f in zip(files, functions)}
    return build_sources(name, texts.pop(f"{name}.c"), header, extra_sources=texts | dict(extra_sources or {}),
                         manifest=manifest, layouts=layouts, directory=directory, cflags=cflags,
                         compiler=compiler, unit_flags={k: v for k, v in per_file.items() if v})


def _megabytes(n: int) -> str:
    return f"{n / 1e6:.2f} MB" if n >= 1e4 else f"{n / 1e3:.1f} kB"


#: Manifest entries written by the build itself; the others come from the caller (and are hashed).
_BUILD_KEYS = ("name", "hash", "abi", "sha256", "size", "casadi", "compiler", "cflags", "functions", "sources",
               "extra_sources", "unit_flags")


def library_sources(lib: Library) -> dict:
    """Everything :func:`build_sources` needs to rebuild ``lib`` byte for byte (same content hash):
    the C texts from its cache entry and the caller's part of its manifest."""
    m, name = lib.manifest, lib.manifest["name"]
    return {"name": name, "source": (lib.folder / f"{name}.c").read_text(),
            "header": (lib.folder / f"{name}.h").read_text(),
            "extra_sources": {f: (lib.folder / f).read_text() for f in m.get("extra_sources", ())},
            "manifest": {k: v for k, v in m.items() if k not in _BUILD_KEYS},
            "layouts": m.get("functions", []), "cflags": tuple(m.get("cflags", DEFAULT_CFLAGS)),
            "unit_flags": {k: tuple(v) for k, v in m.get("unit_flags", {}).items()}}


def _cache_root(directory: str | Path | None) -> Path:
    """The cache root, created (with every missing parent) private to this user: 0700 whatever the
    umask. A folder that cannot be created is a :class:`CacheError` naming ``$DMECH_CACHE``."""
    root = Path(directory) if directory is not None else default_cache_dir()
    where = ("the folder given as directory=" if directory is not None else
             "$DMECH_CACHE" if os.environ.get("DMECH_CACHE") else "the per-user cache folder (from $HOME)")
    if not root.is_absolute() and directory is None:
        raise CacheError(f"the compile cache folder {str(root)!r} ({where}) is not an absolute path (is HOME "
                         "set?); set $DMECH_CACHE to a writable folder, or pass directory=")
    missing = []
    p = root
    try:
        while not p.is_dir():
            missing.append(p)
            if p.parent == p:
                break
            p = p.parent
        for d in reversed(missing):
            try:
                d.mkdir(mode=PRIVATE_FOLDER)
            except FileExistsError:
                if not d.is_dir():
                    raise
                continue
            os.chmod(d, PRIVATE_FOLDER)
    except OSError as e:
        raise CacheError(f"cannot create the compile cache folder {root} ({where}): {e.strerror or e}; set "
                         "$DMECH_CACHE to a writable folder, or pass directory=") from e
    return root


def _hash(parts: Sequence[str]) -> str:
    h = hashlib.sha256()
    for part in parts:
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()


def build_sources(name: str, source: str, header: str, *, extra_sources: dict[str, str] | None = None,
                  manifest: dict | None = None, layouts: Sequence[dict] = (), directory: str | Path | None = None,
                  cflags: Sequence[str] = DEFAULT_CFLAGS, compiler: str | None = None,
                  unit_flags: Mapping[str, Sequence[str]] | None = None) -> Library:
    """Compile and load already generated C (see :func:`build_library`, which generates it).

    Every C source is compiled on its own (in parallel on the available cores) with ``cflags``
    followed by its entry in ``unit_flags`` (file name -> flags), then linked. ``dmech_abi.h``
    (the calling convention) is written next to the sources of every entry. The library is
    loaded once right after the build: a compiler that wrote something unloadable is a
    :class:`CompileError`, and the entry is not kept."""
    cc = compiler or find_compiler()
    if cc is None:
        raise CompileError("no C compiler found (looked for $CC, cc, gcc); install gcc, or use "
                           "backend='vm' to run in CasADi's virtual machine without compiling")
    extra_sources = {k: v for k, v in (extra_sources or {}).items() if k != ABI_HEADER}
    abi_header = template_text(ABI_HEADER)
    extra_manifest = json.loads(json.dumps(manifest or {}, default=str))
    unit_flags = {k: [str(f) for f in v] for k, v in sorted((unit_flags or {}).items()) if v}
    cc_id = _compiler_id(cc)
    digest = _hash([source, header, *[k + v for k, v in sorted(extra_sources.items())], " ".join(cflags), cc_id,
                    ca.__version__, json.dumps(extra_manifest, sort_keys=True), json.dumps(unit_flags, sort_keys=True),
                    f"abi {ABI_VERSION}", abi_header])
    root = _cache_root(directory)
    check_cache_dir(root)
    folder = root / f"{name}-{digest[:16]}"
    found, problem = _entry_problem(folder, digest)
    if found is not None:
        LOG.debug("%s: cache entry %s verified", name, folder)
        return found
    if not os.access(root, os.W_OK):
        raise CacheError(f"the compile cache {root} is read-only and has no valid entry {folder.name} for "
                         f"{name}; pass directory= or set $DMECH_CACHE to a writable folder")
    with FileLock(str(root / f".{name}-{digest[:16]}.lock"), mode=PRIVATE_FILE):
        found, problem = _entry_problem(folder, digest)   # another process may have built it meanwhile
        if found is not None:
            return found
        if problem.startswith("unsafe"):
            warnings.warn(f"the cache entry {folder} is not private ({problem[8:]}: it must be owned by you and "
                          "writable by no one else, or a library planted there would be run); rebuilding it",
                          RuntimeWarning, stacklevel=3)
        elif problem != "missing":
            warnings.warn(f"the cache entry {folder} is corrupt or was altered (its library does not match "
                          "the size and SHA-256 in its manifest); rebuilding it", RuntimeWarning, stacklevel=3)
        _clean_stale_builds(root)
        _build_entry(root, folder, name, digest, cc, cc_id, source, header, abi_header, extra_sources,
                     extra_manifest, layouts, cflags, unit_flags)
    found, problem = _entry_problem(folder, digest)
    if found is None:
        raise CacheError(f"the cache entry {folder} did not verify right after it was built ({problem})")
    try:
        found.cdll   # (kept on the Library: loaded once)
    except OSError as e:
        try:
            _remove_entry(root, folder)
        except OSError:
            pass
        raise CompileError(f"compiling {name} with {cc} produced a library that cannot be loaded ({e}); "
                           "check the compiler (CC) and cflags") from e
    return found


def _remove_entry(root: Path, folder: Path) -> None:
    """Move ``folder`` aside in one rename within ``root`` (so no reader sees it half-deleted),
    then delete it; leftovers are named like build folders and cleaned later."""
    aside = root / f".build-old-{os.getpid()}-{time.monotonic_ns()}"
    os.rename(folder, aside)
    shutil.rmtree(aside, ignore_errors=True)


def _build_entry(root: Path, folder: Path, name: str, digest: str, cc: str, cc_id: str, source: str, header: str,
                 abi_header: str, extra_sources: dict[str, str], extra_manifest: dict, layouts: Sequence[dict],
                 cflags: Sequence[str], unit_flags: dict[str, list[str]]) -> None:
    """Build the entry in a private temporary folder of ``root`` and rename it to ``folder``."""
    tmp = Path(tempfile.mkdtemp(prefix=".build-", dir=root))   # (mkdtemp: 0700)
    try:
        texts = {f"{name}.c": source, f"{name}.h": header, ABI_HEADER: abi_header, **extra_sources}
        try:
            os.chmod(tmp, PRIVATE_FOLDER)
            for fn, text in texts.items():
                write_atomic(tmp / fn, text, PRIVATE_FILE)
        except OSError as e:
            raise CacheError(f"writing the sources of {name} into the compile cache {root} failed ({e}); free "
                             "space there, or set $DMECH_CACHE to another folder") from e
        c_files = [f"{name}.c", *[f for f in extra_sources if f.endswith(".c")]]
        lib_tmp = tmp / f"lib{name}.so"
        compile_, link = _commands(cc, cflags, [tmp / f for f in c_files], lib_tmp, unit_flags)
        size = sum(len(texts[f]) for f in c_files)
        workers = min(len(c_files), _cores())
        longest = max(len(texts[f]) for f in c_files)
        estimate = max(size / workers, longest) / _C_BYTES_PER_SECOND
        LOG.info("compiling %s: %d units, %s of C, with %s (%d at a time); estimated %.0f s", name, len(c_files),
                 _megabytes(size), cc, workers, max(estimate, 1.0))
        tic = time.perf_counter()
        _compile_and_link(compile_, link, [len(texts[f]) for f in c_files], name)
        if not lib_tmp.is_file():
            raise CompileError(f"compiling {name} with {cc} wrote no library {lib_tmp.name}; check the compiler (CC)")
        try:
            for p in tmp.iterdir():   # the compiler's outputs follow the umask: private like the rest
                os.chmod(p, PRIVATE_FILE)
            info = {"name": name, "hash": digest, "abi": ABI_VERSION, "sha256": _file_sha256(lib_tmp),
                    "size": lib_tmp.stat().st_size, "casadi": ca.__version__, "compiler": cc_id,
                    "cflags": list(cflags), "unit_flags": unit_flags, "functions": list(layouts), "sources": c_files,
                    "extra_sources": sorted(extra_sources)} | extra_manifest
            write_atomic(tmp / "manifest.json", json.dumps(info, indent=2, default=str), PRIVATE_FILE)
            if folder.exists() or folder.is_symlink():   # the corrupt or unsafe entry: moved aside, deleted
                _remove_entry(root, folder)
            os.rename(tmp, folder)
        except OSError as e:
            raise CacheError(f"storing the library of {name} in the compile cache {root} failed ({e}); free space "
                             "there, or set $DMECH_CACHE to another folder") from e
        LOG.info("built %s in %.1f s (%s)", name, time.perf_counter() - tic, folder)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _layout(f: ca.Function) -> dict:
    return {"name": f.name(),
            "inputs": {f.name_in(i): list(f.size_in(i)) for i in range(f.n_in())},
            "outputs": {f.name_out(i): list(f.size_out(i)) for i in range(f.n_out())}}


def warn_fallback(reason: str) -> None:
    warnings.warn(f"{reason}; falling back to CasADi's virtual machine (backend='vm'), which is "
                  "several times slower per step", FallbackWarning, stacklevel=3)
