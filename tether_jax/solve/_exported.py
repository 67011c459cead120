"""Compiled programs kept across processes without tracing them again: `exported_jit`.

JAX's persistent compilation cache keys a program on its lowered form, so a warm process
still traces the Python code and lowers it to StableHLO before the cache lookup (about
1.9 s of a warm `tether-jax simulate fig4`: docs/performance.md, "Exported programs").
`exported_jit(fn)` is `eqx.filter_jit(fn)` that also keeps the lowered program itself
(`jax.export`, pickled) in the folder `exported/` of the compilation cache, under a key
computed *without* tracing: the function's name, the structure and static values of its
arguments, the shapes and dtypes of their arrays, the package's source code (and the
file that defines a function from outside it), the versions of JAX, jaxlib, diffrax,
equinox, lineax and optimistix, and the JAX settings that change a trace.  A later
process with the same key loads that program and compiles it (through the persistent
cache: a load, not a compile), skipping the tracing and the lowering.

It is off whenever the compilation cache is off (`TETHER_JAX_CACHE_DIR=off`) and on its
own with `TETHER_JAX_EXPORTS=off`.  Anything that goes wrong while exporting or loading
(an unpicklable static argument, a folder that cannot be written, a corrupt file) falls
back to `eqx.filter_jit` for that call signature: this is a cache, never a source of
errors.  The exported program computes what the traced one does (the same StableHLO,
compiled by the same XLA); `tests/test_exported.py` compares them bit for bit.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import inspect
import io
import os
import pickle
import threading
import warnings
from collections.abc import Callable
from pathlib import Path

import equinox as eqx
import jax

from ..io import write_bytes_atomic
from ..version import source_fingerprint

EXPORTS_ENV = "TETHER_JAX_EXPORTS"
OFF_VALUES = ("off", "0", "false", "no", "none")
FOLDER = "exported"
FORMAT = 1
# above this, the least recently used programs are removed when one is written
MAX_FOLDER_BYTES = 512 * 1024**2
# the packages whose code is traced into the programs (their versions are in the key)
_TRACED_PACKAGES = ("jax", "jaxlib", "diffrax", "equinox", "lineax", "optimistix")
# JAX settings that change what a trace produces
_TRACE_SETTINGS = (
    "jax_enable_x64",
    "jax_numpy_rank_promotion",
    "jax_default_matmul_precision",
    "jax_numpy_dtype_promotion",
)


@dataclasses.dataclass(frozen=True)
class _Array:
    """An array argument in a call signature (a pytree leaf: not a registered node)."""

    shape: tuple
    dtype: str
    weak_type: bool


@dataclasses.dataclass(frozen=True)
class _Slot:
    """The place of the i-th array of a program's output."""

    index: int


def exports_folder() -> Path | None:
    """The folder of the exported programs, or None when they are off.

    `exported/` inside JAX's persistent compilation cache folder (off with it), unless
    `TETHER_JAX_EXPORTS` is one of "off", "0", "false", "no", "none"."""
    if os.environ.get(EXPORTS_ENV, "").strip().lower() in OFF_VALUES:
        return None
    cache = jax.config.jax_compilation_cache_dir
    if not cache or "://" in str(cache):  # off, or not a local folder
        return None
    return Path(cache) / FOLDER


@functools.cache
def _code_digest() -> str:
    """A hash of everything a trace depends on besides the call signature."""
    return source_fingerprint(None, _TRACED_PACKAGES)


def _source_digest(fn: Callable) -> str | None:
    """What the key holds of fn's own code: "" for a function of this package (its
    source is in `_code_digest`), else a hash of the file that defines it (None: no
    file, e.g. a function typed at a prompt; it is not exported).  Helpers that such a
    function calls from other modules are not hashed: edit them and clear the folder."""
    target = inspect.unwrap(fn)
    module = getattr(target, "__module__", None) or ""
    if module == "tether_jax" or module.startswith("tether_jax."):
        return ""
    try:
        path = inspect.getsourcefile(target)
        return hashlib.sha256(Path(path).read_bytes()).hexdigest() if path else None
    except (TypeError, OSError):
        return None


def _settings() -> tuple:
    values = []
    for name in _TRACE_SETTINGS:
        try:
            values.append((name, str(getattr(jax.config, name))))
        except AttributeError:
            values.append((name, None))
    values.append(("backend", jax.default_backend()))
    values.append(("EQX_ON_ERROR", os.environ.get("EQX_ON_ERROR")))
    return tuple(values)


def _signature(args):
    """args with every array replaced by its `_Array` (shape, dtype, weak type)."""

    def spec(x):
        if eqx.is_array(x):
            return _Array(tuple(x.shape), str(x.dtype), bool(getattr(x, "weak_type", False)))
        return x

    return jax.tree.map(spec, args)


def _canonical_bytes(obj) -> bytes:
    """pickle without its memo: equal values give equal bytes whether or not they are
    one object (a string loaded from a file and the same literal in the code)."""
    buffer = io.BytesIO()
    pickler = pickle.Pickler(buffer, protocol=4)
    pickler.fast = True  # no memo (the signature holds no cycles)
    pickler.dump(obj)
    return buffer.getvalue()


def _load(path: Path):
    try:
        with open(path, "rb") as f:
            body = pickle.load(f)
    except Exception:  # none yet, or a corrupt or incompatible file: export it again
        return None
    if not (isinstance(body, dict) and body.get("format") == FORMAT):
        return None
    try:
        os.utime(path)  # its last use, for `_prune`
    except OSError:
        pass
    return body["exported"], body["output"]


def _prune(folder: Path, limit: int = MAX_FOLDER_BYTES) -> None:
    """Remove the least recently used programs while the folder holds over `limit`."""
    files = []
    for p in folder.glob("*.pkl"):
        try:
            st = p.stat()
        except OSError:
            continue
        files.append((st.st_mtime, st.st_size, p))
    total = sum(size for _, size, _ in files)
    for _, size, p in sorted(files):
        if total <= limit:
            break
        p.unlink(missing_ok=True)
        total -= size


def _store(path: Path, exported, output) -> None:
    body = {"format": FORMAT, "exported": exported, "output": output}
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, pickle.dumps(body))
    _prune(path.parent)


def _export(fn: Callable, signature):
    """Trace fn once for `signature` and export it: (Exported, output skeleton)."""
    from jax import export

    output = {}

    def flat(*arrays):
        it = iter(arrays)
        args = jax.tree.map(lambda x: next(it) if isinstance(x, _Array) else x, signature)
        out = fn(*args)
        dynamic, static = eqx.partition(out, eqx.is_array)
        leaves, treedef = jax.tree.flatten(dynamic)
        slots = jax.tree.unflatten(treedef, [_Slot(i) for i in range(len(leaves))])
        output["skeleton"] = eqx.combine(slots, static, is_leaf=lambda x: isinstance(x, _Slot))
        return leaves

    flat.__name__ = getattr(fn, "__name__", "program")
    specs = [
        jax.ShapeDtypeStruct(a.shape, a.dtype, weak_type=a.weak_type)
        for a in jax.tree.leaves(signature)
        if isinstance(a, _Array)
    ]
    # the key holds the JAX version, so the compatibility guarantees that the export
    # checks for custom calls (LAPACK's, on CPU) are not needed
    exported = export.export(
        jax.jit(flat), disabled_checks=[export.DisabledSafetyCheck.custom_call("ALL")]
    )(*specs)
    # the VJP rule is a closure (not picklable) and never used: these programs are run,
    # not differentiated
    return dataclasses.replace(exported, _get_vjp=None), output["skeleton"]


def _runner(exported, skeleton, name: str):
    """A jitted call of the exported program that rebuilds the output pytree."""

    def program(*arrays):
        return exported.call(*arrays)

    program.__name__ = name  # the persistent cache names its entry jit_<name>-...
    compiled = jax.jit(program)

    def run(arrays):
        leaves = compiled(*arrays)
        return jax.tree.map(
            lambda x: leaves[x.index] if isinstance(x, _Slot) else x,
            skeleton,
            is_leaf=lambda x: isinstance(x, _Slot),
        )

    return run


def exported_jit(fn: Callable, *, name: str | None = None) -> Callable:
    """`eqx.filter_jit(fn)` whose programs are also kept as exported StableHLO.

    Arrays are traced, everything else is static (as in `eqx.filter_jit`); fn is called
    with positional arguments only.  See the module docstring for the key and the
    switches.  A call signature whose static values cannot be pickled, or whose export
    fails, runs `eqx.filter_jit(fn)`, as does every call while the exports are off.
    Safe to call from several threads (the sweeps' one per device): a signature is
    prepared once.

    The key holds fn's name, module and arguments, the package's source and, for a
    function defined outside the package, the source file that defines it: fn must
    depend on nothing else (a module-level function, or a wrapper such as
    `eqx.filter_vmap` of one, whose settings are in `name`); a closure is refused.

    Args:
        fn: a pure function of pytrees, its outputs arrays or static values.
        name: the program's name in the key and in the cache folders (default
            fn.__name__); functions that share a name and module must differ in it.

    Returns:
        The wrapped function.

    Raises:
        TypeError: fn is a closure (the values it closes over would not be in the key).
    """
    if inspect.isfunction(fn) and fn.__closure__:
        raise TypeError(
            f"exported_jit: {fn.__qualname__} closes over values the key would not hold; "
            f"pass them as arguments"
        )
    jitted = eqx.filter_jit(fn)
    runners: dict = {}  # this process's programs, by call signature
    lock = threading.Lock()
    name = name or getattr(fn, "__name__", "program")

    @functools.wraps(fn)
    def call(*args):
        folder = exports_folder()
        if folder is None:
            return jitted(*args)
        signature = _signature(args)
        leaves, treedef = jax.tree.flatten(signature)
        try:
            memo = (treedef, tuple(leaves), _settings())
            hash(memo)
        except TypeError:  # an unhashable static value: filter_jit says what is wrong
            return jitted(*args)
        run = runners.get(memo)
        if run is None:
            with lock:
                run = runners.get(memo)
                if run is None:
                    run = _prepare(fn, name, signature, folder)
                    runners[memo] = run = run if run is not None else False
        if not run:
            return jitted(*args)
        return run([x for x in jax.tree.leaves(args) if eqx.is_array(x)])

    call.exported_programs = runners  # for tests: what this process prepared
    return call


def _prepare(fn: Callable, name: str, signature, folder: Path):
    """The runner of one call signature: loaded from `folder`, else exported there
    (None: this signature cannot be exported, use the traced program)."""
    source = _source_digest(fn)
    if source is None:
        return None
    try:
        key = _canonical_bytes(
            (FORMAT, name, getattr(fn, "__module__", None), source, signature, _settings())
        )
    except Exception:  # a static value that cannot be pickled (e.g. a local function)
        return None
    digest = hashlib.sha256(key + _code_digest().encode()).hexdigest()[:32]
    path = folder / f"{name}-{digest}.pkl"
    loaded = _load(path)
    if loaded is None:
        try:
            loaded = _export(fn, signature)
        except Exception as e:
            if isinstance(e, NotImplementedError) and "host_callbacks" in str(e):
                # equinox's checks under EQX_ON_ERROR=raise: jax.export refuses them, as
                # the persistent cache does; traced every time, as the user chose
                return None
            warnings.warn(
                f"tether_jax: {name} could not be exported ({type(e).__name__}: {e}); it "
                f"is traced in every process instead",
                stacklevel=3,
            )
            return None
        try:
            _store(path, *loaded)
        except Exception:  # a read-only or full folder: kept in this process only
            pass
    return _runner(*loaded, name)
