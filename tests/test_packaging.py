"""What a new user installs: the README's two set-up commands, CI running the second one
verbatim, every imported package declared, and the recorded known-good versions
(constraints.txt) consistent with pyproject.toml."""

import ast
import re
import sys
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
# import name -> distribution name, where they differ or the import is optional
DISTRIBUTION = {"distributed": "dask"}
STDLIB = set(sys.stdlib_module_names)


def _setup_commands() -> list[str]:
    """The shell commands of the README's "Set-up" section (fenced blocks)."""
    text = (ROOT / "README.md").read_text()
    section = text.split("## Set-up", 1)[1].split("\n## ", 1)[0]
    return [b.strip() for b in re.findall(r"```\n(.*?)```", section, flags=re.S)]


def _requirements(group: str | None = None) -> list[Requirement]:
    project = PYPROJECT["project"]
    reqs = project["dependencies"] if group is None else project["optional-dependencies"][group]
    return [Requirement(r) for r in reqs]


def _constraints() -> dict[str, Version]:
    pins = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, sep, version = line.partition("==")
            assert sep, f"constraints.txt: {line!r} is not pinned with =="
            pins[_norm(name)] = Version(version)
    return pins


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def test_readme_has_exactly_the_two_setup_commands():
    main, tests = _setup_commands()
    assert main == "pip install . && tether-jax reproduce"
    assert tests == 'pip install ".[test]" && python -m pytest'


def test_ci_runs_the_readme_test_command_verbatim_in_a_fresh_venv():
    ci = (ROOT / ".ci" / "run").read_text()
    command = _setup_commands()[1]
    assert [line for line in ci.splitlines() if line.strip() == command], ci
    assert "python3 -m venv" in ci and "--system-site-packages" not in ci
    assert "mktemp -d" in ci


def _third_party_imports() -> set[str]:
    names = set()
    for path in (ROOT / "tether_jax").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names.update(a.name.split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return {n for n in names if n not in STDLIB and n not in ("tether_jax", "__future__")}


def test_every_imported_package_is_declared():
    declared = {_norm(r.name) for r in _requirements()}
    declared |= {_norm(r.name) for r in _requirements("cluster")}
    missing = {n for n in _third_party_imports() if _norm(DISTRIBUTION.get(n, n)) not in declared}
    assert not missing, f"imported but not declared in pyproject.toml: {sorted(missing)}"


def test_every_dependency_has_a_lower_bound():
    for group in (None, "test", "cluster"):
        for r in _requirements(group):
            assert any(s.operator == ">=" for s in r.specifier), f"{r} has no lower bound"


@pytest.mark.parametrize("group", [None, "test", "cluster"])
def test_constraints_pin_every_dependency_within_pyproject(group):
    pins = _constraints()
    for r in _requirements(group):
        name = _norm(r.name)
        assert name in pins, f"constraints.txt does not pin {r.name} ({r})"
        assert r.specifier.contains(pins[name], prereleases=True), (
            f"constraints.txt pins {r.name}=={pins[name]}, outside pyproject.toml's {r}"
        )


def test_oldest_tested_set_is_the_lower_bounds():
    """constraints-oldest.txt is the oldest set the suite passed with (docs/performance.md):
    each pyproject lower bound is the version it pins."""
    pins = {}
    for line in (ROOT / "constraints-oldest.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, _, version = line.partition("==")
            pins[_norm(name)] = Version(version)
    for r in _requirements():
        lower = [Version(s.version) for s in r.specifier if s.operator == ">="]
        assert _norm(r.name) in pins, f"constraints-oldest.txt does not pin {r.name}"
        assert pins[_norm(r.name)] == lower[0], (
            f"{r.name}: pyproject's lower bound {lower[0]} is not the tested "
            f"{pins[_norm(r.name)]} of constraints-oldest.txt"
        )
