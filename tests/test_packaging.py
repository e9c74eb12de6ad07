"""Packaging: `colcon build` of ros2_ws (build, install and log bases in a temporary directory,
so the repository stays clean) leaves, for every package, what `ros2 run` / `ros2 launch` look
for; package.xml and setup.py agree on the evrr_* dependencies, which are acyclic, and the
code imports only what is declared.
"""

from __future__ import annotations

import ast
import os
import re
import shlex
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
WS = ROOT / "ros2_ws"
COLCON = Path(sys.executable).parent / "colcon"
PACKAGES = ("evrr_msgs_py", "evrr_control", "evrr_drivers")
# The order fixed by the design: each package may use only those before it.
LAYERS = {"evrr_msgs_py": 0, "evrr_control": 1, "evrr_drivers": 2}


def setup_call(pkg: str) -> ast.Call:
    tree = ast.parse((ROOT / pkg / "setup.py").read_text())
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)
             and getattr(n.func, "id", getattr(n.func, "attr", None)) == "setup"]
    assert len(calls) == 1, f"{pkg}/setup.py: expected one setup() call"
    return calls[0]


def setup_keyword(pkg: str, name: str):
    """A literal keyword argument of setup() (the module-level PACKAGE constant resolved)."""
    source = (ROOT / pkg / "setup.py").read_text()
    constants = {
        t.id: n.value.value
        for n in ast.parse(source).body if isinstance(n, ast.Assign)
        for t in n.targets if isinstance(t, ast.Name) and isinstance(n.value, ast.Constant)
    }
    for kw in setup_call(pkg).keywords:
        if kw.arg == name:
            if isinstance(kw.value, ast.Name):
                return constants[kw.value.id]
            return ast.literal_eval(kw.value)
    return None


def console_scripts(pkg: str) -> dict[str, str]:
    entries = (setup_keyword(pkg, "entry_points") or {}).get("console_scripts", [])
    return dict(tuple(part.strip() for part in e.split("=", 1)) for e in entries)


def package_xml(pkg: str) -> ET.Element:
    return ET.parse(ROOT / pkg / "package.xml").getroot()


def xml_evrr_deps(pkg: str) -> set[str]:
    tags = ("depend", "exec_depend", "build_depend", "build_export_depend")
    return {e.text.strip() for t in tags for e in package_xml(pkg).iter(t)
            if e.text and e.text.strip().startswith("evrr_")}


def pip_evrr_deps(pkg: str) -> set[str]:
    reqs = setup_keyword(pkg, "install_requires") or []
    return {re.split(r"[<>=!~;\[ ]", r, maxsplit=1)[0] for r in reqs if r.startswith("evrr_")}


# --------------------------------------------------------------------------- declarations
@pytest.mark.parametrize("pkg", PACKAGES)
def test_package_declarations_are_consistent(pkg: str) -> None:
    root = package_xml(pkg)
    assert root.get("format") == "3"
    assert root.findtext("name") == pkg == setup_keyword(pkg, "name")
    assert root.findtext("version") == setup_keyword(pkg, "version")
    assert root.find("export/build_type").text == "ament_python"
    assert (ROOT / pkg / "resource" / pkg).is_file(), "ament index marker resource/<pkg>"
    assert (ROOT / pkg / "setup.cfg").is_file()
    link = WS / "src" / pkg
    assert link.is_symlink() and link.resolve() == (ROOT / pkg).resolve()
    assert console_scripts(pkg), f"{pkg} declares no executables"


@pytest.mark.parametrize("pkg", PACKAGES)
def test_package_xml_and_setup_py_agree_on_evrr_dependencies(pkg: str) -> None:
    assert xml_evrr_deps(pkg) == pip_evrr_deps(pkg), (
        f"{pkg}: package.xml {sorted(xml_evrr_deps(pkg))} vs setup.py {sorted(pip_evrr_deps(pkg))}"
    )


def test_evrr_dependencies_are_acyclic_and_follow_the_layers() -> None:
    graph = {pkg: xml_evrr_deps(pkg) for pkg in PACKAGES}
    for pkg, deps in graph.items():
        assert deps <= set(PACKAGES), f"{pkg} depends on unknown {deps - set(PACKAGES)}"
        for dep in deps:
            assert LAYERS[dep] < LAYERS[pkg], f"{pkg} -> {dep} breaks the layer order"
    # A topological order exists (the layer check implies it; this states it directly).
    done: list[str] = []
    pending = dict(graph)
    while pending:
        ready = [p for p, d in pending.items() if d <= set(done)]
        assert ready, f"dependency cycle among {sorted(pending)}"
        for p in ready:
            done.append(p)
            del pending[p]


def imported_evrr_packages(pkg: str) -> dict[str, set[str]]:
    """evrr_* top-level packages imported by the package's modules -> importing files."""
    found: dict[str, set[str]] = {}
    for path in (ROOT / pkg / pkg).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for name in names:
                top = name.split(".")[0]
                if top.startswith("evrr_") and top != pkg:
                    found.setdefault(top, set()).add(str(path.relative_to(ROOT)))
    return found


@pytest.mark.parametrize("pkg", PACKAGES)
def test_code_imports_only_declared_evrr_packages(pkg: str) -> None:
    undeclared = {k: v for k, v in imported_evrr_packages(pkg).items() if k not in xml_evrr_deps(pkg)}
    assert not undeclared, f"{pkg} imports undeclared {undeclared}"


# --------------------------------------------------------------------------- colcon build
@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory) -> Path:
    if not COLCON.exists():
        pytest.skip(f"colcon not installed at {COLCON}")
    base = tmp_path_factory.mktemp("colcon")
    cmd = [str(COLCON), "--log-base", str(base / "log"), "build",
           "--base-paths", str(WS / "src"),
           "--build-base", str(base / "build"), "--install-base", str(base / "install")]
    result = subprocess.run(cmd, cwd=base, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-4000:]
    for pkg in PACKAGES:
        assert f"Finished <<< {pkg}" in result.stdout, result.stdout[-4000:]
    return base / "install"


@pytest.mark.parametrize("pkg", PACKAGES)
def test_colcon_installs_what_ros2_run_and_launch_look_for(colcon_install: Path, pkg: str) -> None:
    prefix = colcon_install / pkg
    for exe in console_scripts(pkg):
        path = prefix / "lib" / pkg / exe  # what `ros2 run <pkg> <exe>` executes
        assert path.is_file() and os.access(path, os.X_OK), path
        assert path.read_text().startswith("#!"), f"{path} has no interpreter line"
    marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / pkg
    assert marker.is_file(), marker
    installed_xml = prefix / "share" / pkg / "package.xml"
    assert installed_xml.read_bytes() == (ROOT / pkg / "package.xml").read_bytes()
    for sub in ("launch", "config"):
        for source in sorted((ROOT / pkg / sub).glob("*")):
            if source.suffix in (".py", ".yaml"):
                assert (prefix / "share" / pkg / sub / source.name).is_file(), (pkg, sub, source.name)
    assert (colcon_install / "setup.bash").is_file()


def test_installed_tree_runs_with_its_own_packages(colcon_install: Path, tmp_path: Path) -> None:
    """As a ROS user would: source setup.bash, run lib/evrr_msgs_py/evrr_topics; the modules
    come from the install tree, not from the checkout."""
    script = (
        f"source {shlex.quote(str(colcon_install / 'setup.bash'))} && "
        f"{shlex.quote(sys.executable)} -c 'import evrr_msgs_py; print(evrr_msgs_py.__file__)' && "
        f"\"$(echo $AMENT_PREFIX_PATH | tr ':' '\\n' | grep evrr_msgs_py | head -1)"
        f"/lib/evrr_msgs_py/evrr_topics\""
    )
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "AMENT_PREFIX_PATH")}
    result = subprocess.run(["bash", "-c", script], capture_output=True, text=True, cwd=tmp_path,
                            env=env, timeout=60)
    assert result.returncode == 0, result.stderr
    first, *rest = result.stdout.splitlines()
    assert first.startswith(str(colcon_install / "evrr_msgs_py")), first
    assert any("/evrr/motor_state" in line for line in rest)


def test_the_evrr_colcon_command_line_is_accepted_by_colcon(tmp_path: Path) -> None:
    """`ros2_ws/evrr colcon` passes fixed options to colcon build: colcon must accept them."""
    text = (WS / "evrr").read_text()
    match = re.search(r'exec "\$VENV/bin/colcon" build ?(.*?)"\$@"', text)
    assert match, "ros2_ws/evrr: colcon build line not found"
    options = shlex.split(match.group(1))
    result = subprocess.run([str(COLCON), "--log-base", str(tmp_path / "log"), "build", *options,
                             "--help"], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert result.returncode == 0, f"colcon build {' '.join(options)}: {result.stderr.strip()[-300:]}"
