"""The examples in the documentation run, and the references are complete.

* Every fenced ```python block of docs/api.md and docs/performance.md is executed, each in
  a fresh namespace, in one process (so the JIT caches are shared: the examples reuse a
  few compiled programs), from a temporary folder whose `examples/` is the repository's
  (so nothing is written into the repository).  They use short retrievals
  (`L_final=15e3`) to keep this file under about two minutes on the 2-core machine.
* Every `$ tether-jax ...` line of the ```console blocks of docs/cli.md is parsed by the
  real argparse parser (a typo in an option fails here), and those of blocks not marked
  skipped are run (`tether_jax.cli.main`, the entry point, in this process) and must
  exit with code 0.
* A block preceded by the line `<!-- skip-test -->` is not executed: those simulate for
  minutes (full retrievals, sweeps, `reproduce`), compile a gradient (~1.5 min), or start
  a Dask cluster.  Python ones are still compiled (syntax checked).
* docs/api.md names every public name of the package's top level and of the modules of
  `API_MODULES` (`model`, `model.linear`, `solve`, `sweep`, `sweep.store`,
  `sweep.report`, `sweep.cluster`, `tuning`, `optimal`, `reliability`,
  `reports.reproduction`, `plots`, `io`,
  `progress`): for a module with `__all__`, every name in it (functions, classes and
  constants alike: a package's names live in its private submodules); otherwise every
  function and class defined in the module itself.  docs/cli.md names every command and
  option of `tether-jax`.
"""

import argparse
import importlib
import inspect
import re
import shlex
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
SKIP_MARK = "<!-- skip-test -->"
PYTHON_DOCS = ("api.md", "performance.md")
FENCE = re.compile(r"^```\s*([\w-]*)\s*$")
API_MODULES = (
    "model",
    "model.linear",
    "solve",
    "sweep",
    "sweep.store",
    "sweep.report",
    "sweep.cluster",
    "tuning",
    "optimal",
    "reliability",
    "reports.reproduction",
    "plots",
    "io",
    "progress",
)


def fenced_blocks(path: Path, lang: str):
    """(first line number, code, skipped) of each fenced block of language `lang`."""
    lines = path.read_text().splitlines()
    out, i = [], 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if m is None:
            i += 1
            continue
        start, body = i, []
        i += 1
        while i < len(lines) and lines[i].strip() != "```":
            body.append(lines[i])
            i += 1
        i += 1  # the closing fence
        before = [ln.strip() for ln in lines[:start] if ln.strip()]
        skipped = bool(before) and before[-1] == SKIP_MARK
        if m.group(1) == lang:
            out.append((start + 1, "\n".join(body), skipped))
    return out


PY_BLOCKS = [
    (name, line, code, skipped)
    for name in PYTHON_DOCS
    for line, code, skipped in fenced_blocks(DOCS / name, "python")
]
CONSOLE = [
    (line, cmd, skipped)
    for line, code, skipped in fenced_blocks(DOCS / "cli.md", "console")
    for cmd in code.splitlines()
    if cmd.startswith("$ tether-jax")
]


def _cli_args(cmd: str) -> list[str]:
    return shlex.split(cmd[len("$ tether-jax") :], comments=True)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """A scratch folder with `examples/` linked to the repository's."""
    d = tmp_path_factory.mktemp("docs-examples")
    (d / "examples").symlink_to(ROOT / "examples", target_is_directory=True)
    return d


def test_the_docs_have_examples():
    assert len([b for b in PY_BLOCKS if b[0] == "api.md"]) >= 20
    assert [b for b in PY_BLOCKS if b[0] == "performance.md"]
    assert len(CONSOLE) >= 10 and any(not skipped for _, _, skipped in CONSOLE)


@pytest.mark.parametrize(
    "name, line, code, skipped", PY_BLOCKS, ids=[f"{b[0]}:{b[1]}" for b in PY_BLOCKS]
)
def test_python_example(name, line, code, skipped, workdir, monkeypatch):
    compiled = compile(code, f"docs/{name}:{line}", "exec")  # syntax, even when skipped
    if skipped:
        pytest.skip("marked <!-- skip-test -->: a gradient compile, a cluster or a long run")
    monkeypatch.chdir(workdir)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setattr(tempfile, "tempdir", str(workdir))  # the examples' mkdtemp()
    namespace = {"__name__": f"docs_example_{line}"}
    exec(compiled, namespace)  # noqa: S102 - the documented examples are the test


def _parser():
    from tether_jax.cli import build_parser

    return build_parser()


CONSOLE_IDS = [f"cli.md:{c[0]}:{' '.join(_cli_args(c[1]))[:40]}" for c in CONSOLE]


@pytest.mark.parametrize("line, cmd, skipped", CONSOLE, ids=CONSOLE_IDS)
def test_cli_example(line, cmd, skipped, workdir, monkeypatch, capsys):
    args = _cli_args(cmd)
    if "--help" not in args:  # --help exits from inside argparse
        parsed = _parser().parse_args(args)  # every documented command is valid
        assert callable(parsed.func)
    if skipped:
        pytest.skip("marked <!-- skip-test -->: simulates for minutes or starts a cluster")
    # in this process (the subprocess start-up and JAX import would cost ~3 s each; the
    # entry point `tether-jax` is `tether_jax.cli:main`, the same function)
    from tether_jax.cli import main

    monkeypatch.chdir(workdir)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    try:
        rc = main(args)
    except SystemExit as e:  # --help exits from inside argparse
        rc = e.code
    out = capsys.readouterr()
    assert rc == 0, out.err
    assert out.out.strip()


def _public_names(module):
    """The names docs/api.md must give for `module`: its `__all__` if it has one (a
    package re-exports names defined in its submodules, constants included), else the
    public functions and classes defined in the module itself."""
    if hasattr(module, "__all__"):
        return [n for n in module.__all__ if not n.startswith("_")]
    return [
        n
        for n, o in vars(module).items()
        if not n.startswith("_")
        and (inspect.isfunction(o) or inspect.isclass(o))
        and getattr(o, "__module__", None) == module.__name__
    ]


def test_api_reference_is_complete():
    text = (DOCS / "api.md").read_text()
    names = []
    for mod in ("tether_jax", *(f"tether_jax.{m}" for m in API_MODULES)):
        names += _public_names(importlib.import_module(mod))
    missing = sorted({n for n in names if not re.search(rf"`{re.escape(n)}\b", text)})
    assert not missing, f"docs/api.md does not document: {', '.join(missing)}"


def test_cli_reference_is_complete():
    text = (DOCS / "cli.md").read_text()
    parser = _parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    missing = []
    for name, p in sub.choices.items():
        if f"## `tether-jax {name}`" not in text:
            missing.append(name)
        for action in p._actions:
            for opt in action.option_strings:
                if opt not in ("-h", "--help") and f"`{opt}" not in text:
                    missing.append(f"{name} {opt}")
    assert not missing, f"docs/cli.md does not document: {', '.join(missing)}"
