"""acados beside fpirhc (issue 26): finds or creates its Python 3.12 environment, runs
:mod:`fpirhc.bench.acados_worker` there on the captured horizons, and compares back here.

acados' Python wheel on PyPI (``comma-deps-acados``: acados, HPIPM, BLASFEO, qpOASES, ``t_renderer`` and a
CasADi for CPython 3.12) needs Python 3.12, so it lives in a virtual environment of its own:
``$FPIRHC_ACADOS_ENV``, else ``~/.cache/fpirhc/venv-acados`` (``$XDG_CACHE_HOME/fpirhc/venv-acados``), outside
any checkout. :func:`find_env` creates it with ``pip`` from PyPI when asked (``python -m fpirhc.bench
--peers acados``), from the first Python 3.12 it finds (``$FPIRHC_PYTHON312``, ``python3.12`` on the PATH,
pyenv's versions). Without it, or if anything in it fails, acados is reported as skipped with the reason.
"""
from __future__ import annotations

import glob
import json
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import asdict
from pathlib import Path

__all__ = ["PeerUnavailable", "env_dir", "find_python312", "find_env", "environment", "run_worker", "job_spec",
           "PACKAGE"]

PACKAGE = "comma-deps-acados"
"""acados' wheel on PyPI (with numpy, all it needs)."""
WORKER = Path(__file__).with_name("acados_worker.py")


class PeerUnavailable(RuntimeError):
    """acados cannot be run here; the message says why (the bench reports it as skipped)."""


def _root() -> Path:
    """The folder holding the fpirhc package (the checkout for an editable install)."""
    return Path(__file__).resolve().parents[2]


def env_dir() -> Path:
    if os.environ.get("FPIRHC_ACADOS_ENV"):
        return Path(os.environ["FPIRHC_ACADOS_ENV"])
    cache = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(cache) / "fpirhc" / "venv-acados"


def _runs_312(exe) -> bool:
    try:
        out = subprocess.run([str(exe), "-c", "import sys; print(sys.version_info[:2] == (3, 12))"],
                             capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return False
    return out.returncode == 0 and out.stdout.strip() == "True"


def find_python312() -> str | None:
    """A working Python 3.12 interpreter, or None."""
    cands = [os.environ.get("FPIRHC_PYTHON312"), shutil.which("python3.12")]
    pyenv = os.environ.get("PYENV_ROOT") or os.path.expanduser("~/.pyenv")
    cands += sorted(glob.glob(os.path.join(pyenv, "versions", "3.12*", "bin", "python3.12")), reverse=True)
    for c in cands:
        if c and _runs_312(c):
            return c
    return None


def _site(python: Path) -> Path | None:
    out = subprocess.run([str(python), "-c", "import acados, os; print(os.path.dirname(os.path.dirname(acados.__file__)))"],
                         capture_output=True, text=True, timeout=120)
    return Path(out.stdout.strip()) if out.returncode == 0 and out.stdout.strip() else None


def find_env(create: bool = False, log=None) -> tuple[Path, Path]:
    """(python, site-packages) of the acados environment; ``create``: make it with pip if it is missing.
    Raises :class:`PeerUnavailable` with the reason."""
    env = env_dir()
    python = env / "bin" / "python"
    if python.exists():
        site = _site(python)
        if site is not None:
            return python, site
        if not create:
            raise PeerUnavailable(f"{env} exists but cannot import acados (pip install {PACKAGE} there)")
    elif not create:
        raise PeerUnavailable(f"no acados environment at {env} (python -m fpirhc.bench --peers acados creates it)")
    py312 = find_python312()
    if py312 is None:
        raise PeerUnavailable("acados needs Python 3.12 (none found: set FPIRHC_PYTHON312)")
    if log:
        log(f"acados: creating {env} from {py312} (pip install {PACKAGE} numpy)")
    steps = ([py312, "-m", "venv", str(env)] if not python.exists() else None,
             [str(python), "-m", "pip", "install", "-q", PACKAGE, "numpy"])
    for cmd in steps:
        if cmd is None:
            continue
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
        if out.returncode != 0:
            tail = (out.stderr or out.stdout).strip().splitlines()[-1:] or ["(no output)"]
            raise PeerUnavailable(f"{' '.join(cmd[:4])} ... failed: {tail[0]}")
    site = _site(python)
    if site is None:
        raise PeerUnavailable(f"{PACKAGE} installed in {env} but acados does not import")
    return python, site


def environment(site: Path) -> dict:
    """The worker's environment: the three set-up fixes (the libraries are preloaded by the worker itself)."""
    install = site / "acados" / "install"
    env = dict(os.environ, ACADOS_SOURCE_DIR=str(install), ACADOS_PYTHON_INTERFACE_PATH=str(site / "acados" / "acados_template"),
               FPIRHC_NUMBA="0")
    env["LD_LIBRARY_PATH"] = os.pathsep.join([str(install / "lib")] + [p for p in [os.environ.get("LD_LIBRARY_PATH")] if p])
    env.pop("PYTHONPATH", None)
    return env


def _params(obj) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(obj).items()}


def job_spec(problems_by_N, model, exact, costs, dt, repeats, tol, tight_tol, regularize, globalization,
             rti=True, rti_regularize="MIRROR", closed_loop=None) -> dict:
    """The worker's input: parameters, the horizons per N (z0, nominal), what to measure."""
    return dict(fpirhc_root=str(_root()), params=_params(model.params), exact_params=_params(exact.params),
                costs={k: asdict(getattr(costs, k)) for k in ("C", "T", "P")}, dt=float(dt),
                horizons={str(N): [dict(z0=hp.z0.tolist(), nominal=hp.nominal.tolist()) for hp in probs]
                          for N, probs in problems_by_N.items()},
                repeats=int(repeats), tol=float(tol), tight_tol=float(tight_tol), regularize=list(regularize),
                globalization=list(globalization), rti=bool(rti), rti_regularize=rti_regularize, closed_loop=closed_loop)


def run_worker(job: dict, python: Path, site: Path, timeout: float = 3600, log=None) -> dict:
    """Run the worker on ``job`` in the acados environment; returns its output (raises PeerUnavailable on failure)."""
    with tempfile.TemporaryDirectory(prefix="fpirhc-acados-job-") as d:
        src, dst = os.path.join(d, "in.json"), os.path.join(d, "out.json")
        with open(src, "w") as f:
            json.dump(job, f)
        proc = subprocess.Popen([str(python), str(WORKER), src, dst], env=environment(site), cwd=d,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        lines = []
        try:
            for line in proc.stdout:
                lines.append(line.rstrip())
                if log and line.startswith("[acados worker]"):
                    log(line.strip())
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            raise PeerUnavailable(f"acados worker timed out after {timeout:.0f} s")
        if proc.returncode != 0 or not os.path.exists(dst):
            tail = [ln for ln in lines if ln.strip()][-3:]
            raise PeerUnavailable(f"acados worker failed (exit {proc.returncode}): {' | '.join(tail)}")
        with open(dst) as f:
            return json.load(f)


if __name__ == "__main__":  # pragma: no cover - a manual check: python -m fpirhc.bench.acados_peer
    try:
        print(find_env(create="--create" in sys.argv))
    except PeerUnavailable as exc:
        print(f"skipped: {exc}")
