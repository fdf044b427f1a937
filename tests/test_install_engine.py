"""Preferences → Install Engine from a stock Blender (issue 29, item 1).

A stock Blender is stood in for by a Python holding only bpy 5.0.1 and numpy (what Blender bundles;
made once with pip in ``.cache/stock-blender``). Every run uses a fresh Blender user folder
(``BLENDER_USER_RESOURCES``), the extension zip built from this checkout and installed as an
extension, and real pip / venv runs. The engine's wheels are ``pip download``-ed once into
``.cache/engine-wheels`` (the only step that may reach a package index); every install here is
``--no-index --find-links`` that folder.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from conftest import REPO

pytest.importorskip("bpy")

CACHE = REPO / ".cache"
REQ = REPO / "requirements"
WITHOUT_ENGINE = {"install_engine", "remove_engine", "check_setup", "cancel"}


def _pins() -> str:
    return hashlib.sha256(b"".join((REQ / n).read_bytes() for n in
                                   ("engine.txt", "engine-nodeps.txt", "constraints.txt"))).hexdigest()[:16]


def _stamped(folder: Path, stamp: str, make) -> Path:
    """``folder`` made by ``make(folder)`` once per stamp (reruns reuse it)."""
    mark = folder / ".made-for"
    if mark.is_file() and mark.read_text() == stamp:
        return folder
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    make(folder)
    mark.write_text(stamp)
    return folder


@pytest.fixture(scope="session")
def engine_wheels() -> Path:
    """The pinned engine set as wheels (``pip download``, the same files Install Engine reads)."""
    def make(folder):
        for extra in (["-c", str(REQ / "constraints.txt"), "-r", str(REQ / "engine.txt")],
                      ["--no-deps", "-r", str(REQ / "engine-nodeps.txt")]):
            proc = subprocess.run([sys.executable, "-m", "pip", "download", "-q", "--only-binary", ":all:",
                                   "-d", str(folder)] + extra, capture_output=True, text=True, timeout=1200)
            assert proc.returncode == 0, proc.stderr[-2000:]
    return _stamped(CACHE / "engine-wheels", _pins(), make)


@pytest.fixture(scope="session")
def stock_python() -> Path:
    """A Python holding only bpy 5.0.1 and numpy (and bpy's own requirements), like Blender's."""
    base = Path(getattr(sys, "_base_executable", sys.executable))

    def make(folder):
        started = time.monotonic()
        subprocess.run([str(base), "-m", "venv", str(folder / "venv")], check=True, timeout=300)
        proc = subprocess.run([str(folder / "venv" / "bin" / "python"), "-m", "pip", "install", "-q",
                               "bpy==5.0.1", "numpy>=1.26,<2"], capture_output=True, text=True, timeout=1800)
        assert proc.returncode == 0, proc.stderr[-2000:]
        (folder / "made_in_s").write_text(f"{time.monotonic() - started:.1f}")
    folder = _stamped(CACHE / "stock-blender", "bpy==5.0.1 numpy<2", make)
    python = folder / "venv" / "bin" / "python"
    listed = subprocess.run([str(python), "-c", "import importlib.util as u; print([m for m in "
                             "('scipy', 'torch', 'cv2', 'mediapipe', 'trimesh') if u.find_spec(m)])"],
                            capture_output=True, text=True, timeout=120)
    assert listed.stdout.strip() == "[]", listed.stdout   # nothing of the engine's set
    return python


@pytest.fixture(scope="session")
def extension_zip(tmp_path_factory) -> Path:
    import importlib.util
    import zipfile

    root = Path(importlib.util.find_spec("bpy").submodule_search_locations[0])
    tool = sorted(root.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))[-1]
    out = tmp_path_factory.mktemp("dist")
    proc = subprocess.run([sys.executable, str(tool), "build", "--source-dir", str(REPO), "--output-dir", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (zip_path,) = out.glob("wham_capture-*.zip")
    names = zipfile.ZipFile(zip_path).namelist()
    assert {"requirements/engine.txt", "requirements/engine-nodeps.txt", "requirements/constraints.txt"} <= set(names)
    assert not any(n.startswith(("scripts/", ".venv/", ".cache/")) for n in names)
    return zip_path


_PRELUDE = """
import json, os, sys, time
import bpy

def install(zip_path):
    assert bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                                    enable_on_install=True) == {'FINISHED'}

def enable():
    bpy.ops.preferences.addon_enable(module="bl_ext.user_default.wham_capture")

def prefs():
    return bpy.context.preferences.addons["bl_ext.user_default.wham_capture"].preferences

def run(op, **kw):
    try:
        result = op(**kw)
        return dict(result=sorted(result), message=bpy.context.scene.wham_capture.last_report)
    except RuntimeError as exc:
        return dict(result=["CANCELLED"], message=str(exc).strip())

def engine():
    from bl_ext.user_default.wham_capture.core.jobs import engine_env
    return engine_env, engine_env.engine_env()

def out(value):
    print("RESULT " + json.dumps(value))
"""


def _blender(python: Path, user: Path, code: str, timeout: int = 900) -> dict:
    # no pip configuration either: the install sees the wheel folder and nothing else
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV", "PIP_"))}
    env.update(BLENDER_USER_RESOURCES=str(user), PIP_CONFIG_FILE=os.devnull)
    proc = subprocess.run([str(python), "-c", _PRELUDE + textwrap.dedent(code)], env=env, cwd=str(user.parent),
                          capture_output=True, text=True, timeout=timeout)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, proc.stdout[-3000:] + proc.stderr[-3000:]
    result = json.loads(lines[-1][len("RESULT "):])
    result["stderr"] = proc.stderr
    return result


def _one_line(message: str) -> bool:
    return "\n" not in message.strip() and "Traceback" not in message


def test_a_stock_blender_installs_the_zip_and_every_operator_names_install_engine(stock_python, extension_zip,
                                                                                  tmp_path):
    state = _blender(stock_python, tmp_path / "user", f"""
        install({str(extension_zip)!r})
        reports = {{}}
        for name in sorted(dir(bpy.ops.wham)):
            if name not in {sorted(WITHOUT_ENGINE)!r}:
                reports[name] = run(getattr(bpy.ops.wham, name))
        check = run(bpy.ops.wham.check_setup)
        checks = {{c.name: (c.ok, c.detail, c.fix) for c in bpy.context.scene.wham_capture.setup_checks}}
        out(dict(reports=reports, check=check, checks=checks, python=sys.executable))
    """)
    assert "Traceback" not in state["stderr"], state["stderr"][-3000:]
    assert len(state["reports"]) >= 18, sorted(state["reports"])   # every wham.* operator but the four
    for name, report in state["reports"].items():
        assert report["result"] == ["CANCELLED"], (name, report)
        assert "Install Engine" in report["message"] and _one_line(report["message"]), (name, report)
        assert report["message"].startswith("Error:"), (name, report)     # an error report, one line
    ok, detail, fix = state["checks"]["engine"]
    assert not ok and "Install Engine" in fix and "not installed" in detail
    assert "Install Engine" in state["checks"]["engine environment"][2]
    # the engine's own check, in the stock Python, from the installed extension (which has no scripts/)
    ext_dir = tmp_path / "user" / "extensions" / "user_default" / "wham_capture"
    proc = subprocess.run([str(stock_python), "-m", "wham_blender", "check"], cwd=ext_dir,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert "MISSING torch" in proc.stdout and "ok  numpy" in proc.stdout
    (error,) = proc.stderr.strip().splitlines()
    assert error.startswith("error: missing: cv2, mediapipe, torch, pycolmap, scipy")
    assert 'bpy.ops.wham.install_engine()' in error and "scripts" not in error


def test_install_engine_from_wheels_then_capture_bake_export_and_remove(stock_python, extension_zip, engine_wheels,
                                                                        tmp_path):
    user, out_dir = tmp_path / "user", tmp_path / "out"
    out_dir.mkdir()
    sample = REPO / "samples" / "sample.mp4"
    first = _blender(stock_python, user, f"""
        install({str(extension_zip)!r})
        prefs().engine_wheels_dir = {str(engine_wheels)!r}      # offline: --no-index --find-links
        t = time.monotonic()
        first = run(bpy.ops.wham.install_engine)
        first_s = time.monotonic() - t
        t = time.monotonic()
        second = run(bpy.ops.wham.install_engine)
        second_s = time.monotonic() - t
        engine_env, env = engine()
        out(dict(first=first, first_s=first_s, second=second, second_s=second_s, state=env.state(),
                 python=str(env.python), versions=env.versions(), log=str(env.log)))
    """)
    assert first["first"]["result"] == ["FINISHED"], first
    assert "engine installed" in first["first"]["message"] and "torch 2.13.0" in first["first"]["message"]
    assert first["second"]["result"] == ["FINISHED"] and "nothing to do" in first["second"]["message"]
    assert first["state"] == "CURRENT" and first["versions"]["mediapipe"] == "0.10.21"
    assert first["first_s"] < 180 and first["second_s"] < 10, (first["first_s"], first["second_s"])
    log = Path(first["log"]).read_text()
    assert "--no-index" in log and "Successfully installed" in log
    print(f"\ninstall from the wheel folder: {first['first_s']:.1f} s; second run: {first['second_s']:.1f} s")

    # a new Blender session: the engine is found with no other step; capture, bake, export
    blend, fbx = out_dir / "sample.blend", out_dir / "sample.fbx"
    done = _blender(stock_python, user, f"""
        enable()
        check = run(bpy.ops.wham.check_setup)
        checks = {{c.name: (c.ok, c.detail) for c in bpy.context.scene.wham_capture.setup_checks}}
        bpy.context.scene.wham_capture.camera_mode = 'STATIC'
        captured = run(bpy.ops.wham.capture, filepath={str(sample)!r}, save_blend={str(blend)!r},
                       export_fbx={str(fbx)!r})
        bpy.ops.wm.open_mainfile(filepath={str(blend)!r})
        arms = [o for o in bpy.data.objects if o.type == 'ARMATURE']
        action = arms[0].animation_data.action if arms and arms[0].animation_data else None
        out(dict(check=check, checks=checks, captured=captured, armatures=[a.name for a in arms],
                 bones=len(arms[0].data.bones) if arms else 0, action=action.name if action else "",
                 frames=list(action.frame_range) if action else [],
                 cameras=[o.name for o in bpy.data.objects if o.type == 'CAMERA'],
                 collections=[c.name for c in bpy.data.collections]))
    """)
    assert done["checks"]["engine"][0] and "engine's own environment" in done["checks"]["engine"][1]
    assert done["checks"]["torch"] == [True, done["checks"]["torch"][1]] and "2.13.0" in done["checks"]["torch"][1]
    assert done["checks"]["mediapipe"][0] and "0.10.21" in done["checks"]["mediapipe"][1]
    assert done["captured"]["result"] == ["FINISHED"], done["captured"]
    assert done["armatures"] and done["bones"] >= 24 and done["action"]
    assert done["frames"][1] - done["frames"][0] >= 30
    assert done["cameras"] and any(c.startswith("WHAM") for c in done["collections"])
    assert fbx.stat().st_size > 10_000

    removed = _blender(stock_python, user, """
        enable()
        removed = run(bpy.ops.wham.remove_engine)
        again = run(bpy.ops.wham.remove_engine)
        after = run(bpy.ops.wham.track)
        engine_env, env = engine()
        out(dict(removed=removed, again=again, after=after, state=env.state(), venv=env.venv.exists()))
    """)
    assert removed["removed"]["result"] == ["FINISHED"] and "removed" in removed["removed"]["message"]
    assert "no engine to remove" in removed["again"]["message"]
    assert removed["state"] == "NONE" and not removed["venv"]
    assert removed["after"]["result"] == ["CANCELLED"] and "Install Engine" in removed["after"]["message"]


def test_cancel_midway_leaves_a_usable_state_and_the_next_install_resumes(stock_python, extension_zip,
                                                                          engine_wheels, tmp_path):
    state = _blender(stock_python, tmp_path / "user", f"""
        import threading
        install({str(extension_zip)!r})
        prefs().engine_wheels_dir = {str(engine_wheels)!r}
        from bl_ext.user_default.wham_capture.core.jobs import job as jobs
        seen = {{}}

        def cancel_when_installing():
            while True:
                job = jobs.active_job()
                if job is not None and "installing" in job.progress.stage and job.progress.done >= 3:
                    seen["stage"], seen["done"] = job.progress.stage, job.progress.done
                    seen["pid"] = job.process.pid
                    jobs.cancel_active()
                    return
                time.sleep(0.05)

        threading.Thread(target=cancel_when_installing, daemon=True).start()
        cancelled = run(bpy.ops.wham.install_engine)
        engine_env, env = engine()
        try:
            os.kill(seen["pid"], 0)
            pip_alive = True
        except ProcessLookupError:
            pip_alive = False
        mid = dict(state=env.state(), track=run(bpy.ops.wham.track), lock=env.lock.exists())
        t = time.monotonic()
        resumed = run(bpy.ops.wham.install_engine)
        out(dict(seen=seen, cancelled=cancelled, pip_alive=pip_alive, mid=mid, resumed=resumed,
                 resumed_s=time.monotonic() - t, state=env.state()))
    """)
    assert state["seen"]["done"] >= 3
    assert state["cancelled"]["result"] == ["CANCELLED"] and "cancelled" in state["cancelled"]["message"]
    assert _one_line(state["cancelled"]["message"]) and not state["pip_alive"]
    assert state["mid"]["state"] == "INCOMPLETE" and not state["mid"]["lock"]          # not used half-done
    assert "Install Engine" in state["mid"]["track"]["message"]
    assert state["resumed"]["result"] == ["FINISHED"] and state["state"] == "CURRENT"
    print(f"\nresumed install after a cancel: {state['resumed_s']:.1f} s")


def test_bad_wheel_folders_and_a_second_install_each_end_in_one_line(stock_python, extension_zip, tmp_path):
    empty, broken = tmp_path / "empty", tmp_path / "broken"
    empty.mkdir()
    broken.mkdir()
    (broken / "numpy-1.26.4-cp311-cp311-manylinux_2_17_x86_64.manylinux2014_x86_64.whl").write_bytes(b"not a zip")
    state = _blender(stock_python, tmp_path / "user", f"""
        install({str(extension_zip)!r})
        engine_env, env = engine()
        results = dict(
            missing=run(bpy.ops.wham.install_engine, wheels_dir={str(tmp_path / "nowhere")!r}),
            empty=run(bpy.ops.wham.install_engine, wheels_dir={str(empty)!r}),
            broken=run(bpy.ops.wham.install_engine, wheels_dir={str(broken)!r}))
        results["after_broken"] = dict(state=env.state(), track=run(bpy.ops.wham.track))
        # a second install while one runs in this Blender, and while another process holds the lock
        from bl_ext.user_default.wham_capture.core.jobs import job as jobs
        job = jobs.begin(engine_env.EngineInstallJob(env, {str(broken)!r}))
        results["while_running"] = run(bpy.ops.wham.install_engine, wheels_dir={str(broken)!r})
        results["remove_while_running"] = run(bpy.ops.wham.remove_engine)
        job.cancel(); job.wait(); jobs.end(job)
        env.lock.write_text(str(os.getppid()))            # a live process that holds the lock
        results["other_process"] = run(bpy.ops.wham.install_engine, wheels_dir={str(broken)!r})
        env.lock.unlink()
        out(results)
    """)
    assert "wheel folder not found" in state["missing"]["message"]
    assert "holds no .whl files" in state["empty"]["message"] and "pip download" in state["empty"]["message"]
    assert "broken wheel" in state["broken"]["message"] and str(broken) in state["broken"]["message"]
    assert state["after_broken"]["state"] in ("INCOMPLETE", "NONE")
    assert "Install Engine" in state["after_broken"]["track"]["message"]
    assert "still running" in state["while_running"]["message"]
    assert "cancel it first" in state["remove_while_running"]["message"]
    assert "another Blender" in state["other_process"]["message"]
    for key in ("missing", "empty", "broken", "while_running", "remove_while_running", "other_process"):
        assert state[key]["result"] == ["CANCELLED"] and _one_line(state[key]["message"]), (key, state[key])


def _small_filesystem(path: Path, size: str):
    """A tmpfs of ``size`` at ``path`` (root, as in this project's CI container), or None."""
    path.mkdir(parents=True)
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                          capture_output=True, text=True)
    return proc.returncode == 0


def test_no_space_is_one_line_before_and_during_the_install(stock_python, extension_zip, engine_wheels, tmp_path):
    tiny, small = tmp_path / "tiny", tmp_path / "small"
    if not (_small_filesystem(tiny, "64m") and _small_filesystem(small, "700m")):
        pytest.skip("no space: mounting a tmpfs needs root (mount -t tmpfs)")
    try:
        before = _blender(stock_python, tiny / "user", f"""
            install({str(extension_zip)!r})
            out(dict(install=run(bpy.ops.wham.install_engine, wheels_dir={str(engine_wheels)!r})))
        """)
        # enough space for the check of a half-made environment, not for torch: pip runs out mid-way
        during = _blender(stock_python, small / "user", f"""
            import subprocess
            install({str(extension_zip)!r})
            engine_env, env = engine()
            env.root.mkdir(parents=True, exist_ok=True)
            subprocess.run([sys.executable, "-m", "venv", str(env.venv)], check=True)
            result = run(bpy.ops.wham.install_engine, wheels_dir={str(engine_wheels)!r})
            out(dict(install=result, state=env.state(), track=run(bpy.ops.wham.track)))
        """)
    finally:
        for path in (tiny, small):
            subprocess.run(["umount", str(path)], capture_output=True)
    assert "not enough free disk space" in before["install"]["message"] and _one_line(before["install"]["message"])
    assert "disk is full" in during["install"]["message"] and _one_line(during["install"]["message"])
    assert during["state"] == "INCOMPLETE" and "Install Engine" in during["track"]["message"]
