"""tests/conftest.py under CI=true: a skip for a missing dependency or missing ../shared fails;
only licensed-weights and GPU tests may skip. Runs the real pytest on a scratch test folder
that uses this repo's conftest.py."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent

SCRATCH_TESTS = {
    "test_missing_module.py": 'import pytest\npytest.importorskip("no_such_module_wham")\n'
                              'def test_a():\n    pass\n',
    "test_missing_shared.py": 'from conftest import shared_path\n'
                              'def test_b():\n    shared_path("no", "such", "fact.npz")\n',
    "test_allowed.py": 'import pytest\n'
                       '@pytest.mark.licensed_weights\n'
                       'def test_c():\n    pytest.skip("SMPL_NEUTRAL.pkl is not here")\n'
                       '@pytest.mark.gpu\n'
                       'def test_d():\n    pytest.skip("no CUDA")\n'
                       'def test_e():\n    pytest.skip("licensed weights: the official checkpoint")\n'
                       '@pytest.mark.xfail(reason="known", strict=True)\n'
                       'def test_f():\n    assert False\n',
}


def _run(folder: Path, ci: str | None, *extra: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    if ci is not None:
        env["CI"] = ci
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-rA", "-p", "no:cacheprovider",
                           *extra, str(folder)], cwd=folder, env=env, capture_output=True, text=True,
                          timeout=120)


@pytest.fixture
def scratch(tmp_path):
    shutil.copy(HERE / "conftest.py", tmp_path / "conftest.py")
    shutil.copy(HERE.parent / "pytest.ini", tmp_path / "pytest.ini")
    (tmp_path / "pytest.ini").write_text((tmp_path / "pytest.ini").read_text()
                                         .replace("testpaths = tests\n", ""))
    for name, text in SCRATCH_TESTS.items():
        (tmp_path / name).write_text(text)
    return tmp_path


def test_under_ci_a_missing_dependency_or_shared_fact_fails(scratch):
    run = _run(scratch, "true")
    out = run.stdout + run.stderr
    assert run.returncode != 0 and "ERROR collecting test_missing_module.py" in out, out
    assert "only licensed-weights and GPU tests may skip" in out
    run = _run(scratch, "true", "--continue-on-collection-errors")
    out = run.stdout + run.stderr
    assert run.returncode == 1, out
    assert "1 failed" in out and "1 error" in out, out          # test_b fails, module a errors
    assert "no_such_module_wham" in out and "../shared/no/such/fact.npz" in out
    assert "3 skipped" in out and "1 xfailed" in out, out      # the allowed ones still skip


def test_outside_ci_the_same_skips_only_skip(scratch):
    run = _run(scratch, None)
    out = run.stdout + run.stderr
    assert run.returncode == 0, out
    assert "5 skipped" in out and "1 xfailed" in out, out
