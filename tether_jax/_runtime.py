"""Process-wide settings tether_jax applies once, when it is imported.

Three settings, each a documented effect on the whole Python process (docs/performance.md,
"Compilation cache"):

* float64 (`jax_enable_x64`): the model needs it; every public result is float64.
* `EQX_ON_ERROR=nan` as the default for equinox's runtime checks (unless the variable is
  already set).  The checks diffrax places in every solve (e.g. that the save times are
  increasing) are otherwise host callbacks, and JAX never writes a program with a host
  callback to its persistent compilation cache; with "nan" a failed check gives NaN,
  which the solve reports as a status, like every other failure inside compiled code.
* JAX's persistent compilation cache, in a per-user folder (`default_cache_dir`), so a
  program compiled once is reused by later processes (the CLI, the notebooks, the test
  suite).  `TETHER_JAX_CACHE_DIR=/some/folder` moves it, `TETHER_JAX_CACHE_DIR=off`
  turns it off, and a cache folder the user gave JAX itself (`JAX_COMPILATION_CACHE_DIR`
  or `jax.config`) is left alone.
"""

from __future__ import annotations

import importlib.util
import os
import sys
import warnings
from pathlib import Path

CACHE_ENV = "TETHER_JAX_CACHE_DIR"
OFF_VALUES = ("off", "0", "false", "no", "none")
# entries of programs that compile faster than this are not written.  JAX's own default
# is 1 s; 0 writes every program, also the one-primitive programs of op-by-op (eager)
# code in notebooks and tests, each compiled in milliseconds but thousands of them: a
# warm run of eager-heavy tests took 17 s with 0 against 42 s with 0.1 (the 845 small
# entries they added: 3.7 MB; docs/performance.md, "The test suite's time")
MIN_COMPILE_TIME_S = 0.0
MIN_COMPILE_ENV = "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"
# LRU eviction above this, where JAX supports it and the `filelock` package is installed
# (otherwise the folder grows until it is cleared by hand)
MAX_CACHE_BYTES = 4 * 1024**3


def set_equinox_error_mode(environ=os.environ, modules=sys.modules) -> None:
    """Default `EQX_ON_ERROR` to "nan" (see the module docstring) unless the user set it.

    equinox reads the variable once, at its import, into `equinox._errors.EQX_ON_ERROR`,
    which its checks read when a program is traced (equinox 0.11 to 0.13); when equinox
    was imported first (any script sorted by isort imports it before tether_jax), that
    value is set too, so the import order does not matter."""
    if "EQX_ON_ERROR" in environ:
        return
    environ["EQX_ON_ERROR"] = "nan"
    for name in ("equinox._config", "equinox._errors"):
        module = modules.get(name)
        if module is not None and hasattr(module, "EQX_ON_ERROR"):
            module.EQX_ON_ERROR = "nan"


def default_cache_dir(environ=os.environ) -> Path:
    """$XDG_CACHE_HOME/tether_jax/jax, or ~/.cache/tether_jax/jax."""
    home = environ.get("HOME") or os.path.expanduser("~")
    base = environ.get("XDG_CACHE_HOME") or os.path.join(home, ".cache")
    return Path(base) / "tether_jax" / "jax"


def cache_dir_from_env(environ=os.environ) -> Path | None:
    """The cache folder `TETHER_JAX_CACHE_DIR` asks for (None: off), else the default."""
    value = environ.get(CACHE_ENV)
    if value is None:
        return default_cache_dir(environ)
    if value.strip().lower() in OFF_VALUES or not value.strip():
        return None
    return Path(value).expanduser()


def enable_compilation_cache(path: str | os.PathLike | None) -> Path | None:
    """Use `path` as JAX's persistent compilation cache (None: leave it off).

    Returns the folder in use, or None.  A folder already configured in JAX (by the
    user) wins.  A folder that cannot be created turns the cache off with a warning
    instead of failing the import."""
    import jax

    current = jax.config.jax_compilation_cache_dir
    if current:
        return Path(current)
    if path is None:
        return None
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        warnings.warn(
            f"tether_jax: cannot create the compilation cache folder {path} ({e}); "
            f"compiled programs will not be reused across processes (set {CACHE_ENV} "
            f"to a writable folder, or to 'off')",
            stacklevel=2,
        )
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    if MIN_COMPILE_ENV not in os.environ:  # the user's own JAX setting wins
        jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_TIME_S)
    try:  # JAX reads the folder once, at its first compile: make it read it again
        from jax.experimental.compilation_cache import compilation_cache

        compilation_cache.reset_cache()
    except (ImportError, AttributeError):
        pass
    if importlib.util.find_spec("filelock") is not None:  # JAX's LRU eviction needs it
        try:
            jax.config.update("jax_compilation_cache_max_size", MAX_CACHE_BYTES)
        except AttributeError:  # an older JAX without LRU eviction
            pass
    return path


def compilation_cache_dir() -> Path | None:
    """The persistent compilation cache folder in use (None: off)."""
    import jax

    current = jax.config.jax_compilation_cache_dir
    return Path(current) if current else None


def configure() -> None:
    """Apply the three settings of the module docstring (called by `tether_jax` once)."""
    set_equinox_error_mode()
    import jax

    jax.config.update("jax_enable_x64", True)
    enable_compilation_cache(cache_dir_from_env())
