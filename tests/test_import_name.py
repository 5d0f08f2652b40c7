"""One import name: the project's folders import, and install, only as `coopsense.*`."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("agents", "broker_sim", "cli", "protocol")
_NOT_SOURCE = (".*", "build", "out", "*.egg-info", "__pycache__")


def _modules() -> list[str]:
    """Every module of the four folders, by the name it must import under."""
    names = []
    for folder in FOLDERS:
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            names.append(".".join(("coopsense", *parts)))
    return names


def _top_level_imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_the_code_and_the_tests_import_the_folders_only_as_coopsense() -> None:
    # coopsense/ itself holds links to the folders: its own files only.
    sources = [p for d in (*FOLDERS, "tests") for p in (ROOT / d).rglob("*.py")]
    sources += (ROOT / "coopsense").glob("*.py")
    assert len(sources) > 100
    offenders = {
        str(p.relative_to(ROOT)): sorted(_top_level_imports(p) & set(FOLDERS)) for p in sources
    }
    assert {k: v for k, v in offenders.items() if v} == {}


def test_outside_the_checkout_every_module_imports_as_coopsense_and_no_folder_name_does(
    tmp_path: Path,
) -> None:
    modules = _modules()
    script = (
        "import importlib, sys\n"
        f"for name in {modules!r}:\n"
        "    importlib.import_module(name)\n"
        f"for name in {list(FOLDERS)!r}:\n"
        "    try:\n"
        "        importlib.import_module(name)\n"
        "    except ModuleNotFoundError:\n"
        "        continue\n"
        "    sys.exit(f'{name} imports outside the checkout')\n"
        "print(len(sys.modules))\n"
    )
    # -I: no current folder, script folder or PYTHONPATH on sys.path; only what is installed.
    done = subprocess.run(
        [sys.executable, "-I", "-c", script],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert int(done.stdout) > len(modules)


def test_this_test_session_holds_each_module_under_one_name_only() -> None:
    import coopsense.cli.app  # noqa: F401 - any of ours: the session must hold some

    ours = {
        name: mod
        for name, mod in sys.modules.items()
        if name.split(".")[0] in {*FOLDERS, "coopsense"}
    }
    assert any(name.startswith("coopsense.") for name in ours)
    assert [name for name in ours if name.split(".")[0] in FOLDERS] == []
    files = [Path(f).resolve() for m in ours.values() if (f := getattr(m, "__file__", None))]
    assert len(files) == len(set(files))


@pytest.mark.slow
def test_the_wheel_holds_every_module_under_coopsense_and_nothing_else(tmp_path: Path) -> None:
    # Built from a copy: setuptools builds in the source tree, which must stay as it was.
    source = tmp_path / "source"
    shutil.copytree(ROOT, source, symlinks=True, ignore=shutil.ignore_patterns(*_NOT_SOURCE))
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--quiet",
            "-w",
            str(tmp_path),
            str(source),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    (wheel,) = tmp_path.glob("coopsense-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert {n.split("/")[0] for n in names} == {
        "coopsense",
        wheel.name.split("-py")[0] + ".dist-info",
    }
    packaged = {n.removesuffix(".py").replace("/", ".").removesuffix(".__init__") for n in names}
    assert set(_modules()) <= packaged
