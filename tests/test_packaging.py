"""Packaging and first contact (issue 13): a quiet install that ships every YAML file, and a .gitignore that hides
no tracked file."""
from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SETUP = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def _yaml_dirs():
    """{package name: folder} of every folder under conf/ and sweeps/ that holds YAML files."""
    out = {}
    for top, pkg in (("conf", "fpirhc._conf"), ("sweeps", "fpirhc._sweeps")):
        for d in [ROOT / top, *sorted(p for p in (ROOT / top).rglob("*") if p.is_dir())]:
            if any(d.glob("*.yaml")):
                out[".".join([pkg, *d.relative_to(ROOT / top).parts])] = d
    return out


def test_every_yaml_folder_is_a_listed_package_with_its_yaml():
    dirs = _yaml_dirs()
    assert {"fpirhc._conf", "fpirhc._conf.scenario", "fpirhc._conf.hydra.launcher", "fpirhc._sweeps"} <= set(dirs)
    for pkg in dirs:
        assert pkg in SETUP["packages"], f"{pkg} missing from [tool.setuptools] packages"
        assert "*.yaml" in SETUP["package-data"].get(pkg, []), f"{pkg} has no '*.yaml' package-data"


def test_every_python_package_is_listed():
    for d in sorted(p for p in (ROOT / "fpirhc").rglob("*") if p.is_dir() and "__pycache__" not in p.parts):
        if any(d.glob("*.py")):
            name = ".".join(d.relative_to(ROOT).parts)
            assert name in SETUP["packages"], f"{name} missing from [tool.setuptools] packages"


def _git(*args):
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, timeout=60)


def test_gitignore_hides_no_tracked_file():
    res = _git("ls-files", "--cached", "--ignored", "--exclude-standard")
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "", "tracked files that .gitignore matches:\n" + res.stdout


@pytest.mark.parametrize("path", ["conf/config.yaml", "fpirhc/results/load.py", "fpirhc/results/new_module.py",
                                  "sweeps/paper.yaml"])
def test_gitignore_leaves_sources_alone(path):
    assert _git("check-ignore", "-q", path).returncode == 1, f"{path} is ignored"


@pytest.mark.parametrize("path", ["results/runs/x.parquet", "paper_out/store/runs/x.parquet", "multirun/a/b.log",
                                  "outputs/x.log", ".venv/bin/python"])
def test_gitignore_hides_what_runs_write(path):
    assert _git("check-ignore", "-q", path).returncode == 0, f"{path} is not ignored"


@pytest.mark.slow
def test_wheel_builds_quietly_with_every_yaml(tmp_path):
    files = _git("ls-files", "--cached", "--others", "--exclude-standard").stdout.split()
    src = tmp_path / "src"
    for f in files:
        if (ROOT / f).is_file():
            (src / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / f, src / f)
    res = subprocess.run([sys.executable, "-m", "build", "--wheel", "--outdir", str(tmp_path / "dist"), str(src)],
                         capture_output=True, text=True, timeout=600)
    log = res.stdout + res.stderr
    assert "would be ignored" not in log
    if res.returncode != 0 and any(s in log for s in ("NewConnectionError", "No matching distribution",
                                                      "Could not find a version", "Temporary failure")):
        pytest.skip("the isolated build could not fetch setuptools (offline)")
    assert res.returncode == 0, log[-3000:]
    wheel = next((tmp_path / "dist").glob("*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    want = [f"fpirhc/_conf/{p.relative_to(ROOT / 'conf').as_posix()}" for p in (ROOT / "conf").rglob("*.yaml")]
    want += [f"fpirhc/_sweeps/{p.name}" for p in (ROOT / "sweeps").glob("*.yaml")]
    assert len(want) >= 30
    missing = [w for w in want if w not in names]
    assert not missing, missing
    assert {"fpirhc/results/load.py", "fpirhc/results/summary.py", "fpirhc/runs/config.py"} <= names
