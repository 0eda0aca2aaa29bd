"""Import rules of the hardware package (the layers contract in pyproject.toml does not list
it): the estimator and the controller import neither the simulator nor the hardware package,
and cflib (GPL-2.0, the optional [hardware] extra) is imported only by hardware/_cflib.py, only
inside functions, so `import cnmhe.hardware` works without it."""

import ast
from pathlib import Path

import cnmhe

SRC = Path(cnmhe.__file__).parent


def _imports(path: Path, top_level_only: bool = False) -> list[str]:
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    names = []
    for node in nodes:
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.append(node.module)
    return names


def test_estimation_and_control_import_neither_sim_nor_hardware():
    for pkg in ("estimation", "control"):
        for path in (SRC / pkg).glob("*.py"):
            bad = [n for n in _imports(path)
                   if n.startswith(("cnmhe.sim", "cnmhe.hardware", "cflib"))]
            assert bad == [], f"{path.name} imports {bad}"


def test_cflib_only_in_the_adapter_and_only_lazily():
    users = []
    for path in SRC.rglob("*.py"):
        if any(n == "cflib" or n.startswith("cflib.") for n in _imports(path)):
            users.append(path.relative_to(SRC).as_posix())
    assert users in ([], ["hardware/_cflib.py"])
    adapter = SRC / "hardware" / "_cflib.py"
    if adapter.exists():
        top = _imports(adapter, top_level_only=True)
        assert not any(n.startswith("cflib") for n in top), top


def test_motioncapture_only_in_the_mocap_source_and_only_lazily():
    users = [path.relative_to(SRC).as_posix() for path in SRC.rglob("*.py")
             if any(n == "motioncapture" or n.startswith("motioncapture.")
                    for n in _imports(path))]
    assert users == ["hardware/_mocap.py"]
    top = _imports(SRC / "hardware" / "_mocap.py", top_level_only=True)
    assert not any(n.startswith("motioncapture") for n in top), top
    # the source is the cflib adapter's alone: the simulated vehicle and the loop do not use it
    mocap_users = [path.name for path in (SRC / "hardware").glob("*.py")
                   if "cnmhe.hardware._mocap" in _imports(path)]
    assert sorted(mocap_users) == ["__init__.py", "_cflib.py"]


def test_the_hardware_package_imports_nothing_above_it():
    for path in (SRC / "hardware").glob("*.py"):
        bad = [n for n in _imports(path) if n.startswith("cnmhe.cli")]
        assert bad == [], f"{path.name} imports {bad}"
