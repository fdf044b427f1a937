"""Cancelling a long step (from another thread, as wham.cancel does) restores the scene.

In background mode the operators run synchronously, so the cancel comes from a helper thread
that calls ``core.jobs.job.cancel_active()`` (the function behind ``wham.cancel`` and Esc) while the
real stage is running: MediaPipe tracking of a clip, or the bake of a long results file.
"""
from __future__ import annotations

import threading
import time

import pytest

import test_ui_support as support

bpy = pytest.importorskip("bpy")
support.extension()
from wham_capture.core.jobs import job as jobs  # noqa: E402


@pytest.fixture(autouse=True)
def prefs(tmp_path):
    return support.fresh_scene(tmp_path / "cache")


def _cancel_when(condition, timeout: float = 120.0) -> dict:
    """Start a thread that cancels the active job once ``condition(job)`` holds (an event the
    job reports, never a fixed delay); records when."""
    record = {}

    def run():
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            job = jobs.active_job()
            if job is not None and condition(job):
                record["at"] = time.monotonic()
                record["cancelled"] = jobs.cancel_active()
                return
            time.sleep(0.01)
    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    record["thread"] = thread
    return record


def test_cancel_during_tracking_returns_within_a_second_and_keeps_nothing(tmp_path):
    props = bpy.context.scene.wham_capture
    clip = support.write_clip(tmp_path / "long.mp4", n_frames=240)
    bpy.ops.wham.import_clip(filepath=str(clip))
    before = support.scene_state(), support.props_state(props)
    # cancel once the tracking stage has reported its second frame: mid-stage on any CPU
    record = _cancel_when(lambda job: job.progress.stage == "track people" and job.progress.done >= 2)
    result = bpy.ops.wham.track()
    returned = time.monotonic()
    record["thread"].join(5)
    assert record.get("cancelled"), "the tracking stage never reported progress"
    assert result == {'CANCELLED'}
    assert returned - record["at"] < 1.0
    assert (support.scene_state(), support.props_state(props)) == before
    assert "cancelled" in props.last_report
    assert not list((tmp_path / "cache").rglob("tracks-*.npz"))
    assert jobs.active_job() is None


def test_cancel_during_bake_removes_the_half_made_capture(tmp_path):
    props = bpy.context.scene.wham_capture
    results = tmp_path / "long.npz"
    support.walk_results(n_frames=600, persons=(1, 2)).save(results)
    props.results_file, props.with_mesh, props.with_camera = str(results), False, False
    before = support.scene_state(), support.props_state(props)
    record = _cancel_when(lambda job: isinstance(job, jobs.InlineJob))
    assert bpy.ops.wham.bake() == {'CANCELLED'}
    record["thread"].join(5)
    assert record.get("cancelled")
    assert (support.scene_state(), support.props_state(props)) == before
    assert bpy.ops.wham.bake() == {'FINISHED'}         # and the next run is not blocked


def test_cancel_during_the_preview_render_writes_nothing_and_restores_the_render_settings(tmp_path):
    props = bpy.context.scene.wham_capture
    clip = support.write_clip(tmp_path / "walk.mp4")
    support.walk_results(str(clip)).save(tmp_path / "walk.npz")
    props.clip_path, props.results_file, props.with_mesh = str(clip), str(tmp_path / "walk.npz"), False
    assert bpy.ops.wham.bake() == {'FINISHED'}
    render = bpy.context.scene.render
    before = (render.engine, render.film_transparent, render.filepath, render.resolution_percentage,
              support.scene_state())
    record = _cancel_when(lambda job: isinstance(job, jobs.InlineJob) and job.progress.done >= 1)
    out = tmp_path / "preview"
    assert bpy.ops.wham.render_preview(directory=str(out), resolution_percent=25) == {'CANCELLED'}
    record["thread"].join(5)
    assert record.get("cancelled") and not out.exists()
    assert (render.engine, render.film_transparent, render.filepath, render.resolution_percentage,
            support.scene_state()) == before


class ModalDriver:
    """Plays Blender's window manager for an operator's modal methods (headless has no event loop).

    Attributes set by the operator live on the driver; methods come from the operator class and
    run unchanged. Events are a type/value pair, the only fields the operators read.
    """

    def __init__(self, op_class, **properties):
        self.op_class, self.reports = op_class, []
        self.__dict__.update(properties)          # the operator's own properties, as Blender would set them

    def __getattr__(self, name):
        attr = getattr(self.op_class, name)
        return attr.__get__(self) if callable(attr) else attr

    def report(self, level, message):
        self.reports.append((set(level), message))

    def run(self, context, escape_when=None, timeout: float = 120.0, tick: float = 0.1):
        """Tick the timer every ``tick`` s (Blender's timer period is 0.1 s; pressing Esc once, at
        the first tick where ``escape_when(props)`` holds — an event the job reported, never a
        fixed delay); return the result, the status log and when Esc was pressed."""
        from types import SimpleNamespace

        self._start(context)
        self._timer = context.window_manager.event_timer_add(0.1, window=context.window)
        started, seen, escaped = time.monotonic(), [], None
        while time.monotonic() - started < timeout:
            if escape_when is not None and escaped is None and escape_when(context.scene.wham_capture):
                escaped = time.monotonic()
                assert self.modal(context, SimpleNamespace(type='ESC', value='PRESS')) == {'RUNNING_MODAL'}
            assert self.modal(context, SimpleNamespace(type='MOUSEMOVE', value='NOTHING')) == {'PASS_THROUGH'}
            result = self.modal(context, SimpleNamespace(type='TIMER', value='NOTHING'))
            props = context.scene.wham_capture
            seen.append((props.job_running, props.job_stage, props.job_progress))
            if result != {'RUNNING_MODAL'}:
                return result, seen, escaped
            time.sleep(tick)
        raise AssertionError("the modal loop did not finish")


def test_modal_loop_shows_progress_then_applies_the_result(tmp_path):
    # A tick must land inside the job to see a partial fraction: 12 frames finished between two
    # 0.1 s ticks on a loaded machine (flaky) and would on any fast CPU, so the clip is longer and
    # the status is sampled every 20 ms (the operator handles any timer rate).
    clip = support.write_clip(tmp_path / "clip.mp4", n_frames=60)
    bpy.ops.wham.import_clip(filepath=str(clip))
    driver = ModalDriver(bpy.types.WHAM_OT_track)
    result, seen, _ = driver.run(bpy.context, tick=0.02)
    assert result == {'FINISHED'}
    assert any(running and stage == "track people" and 0 < frac < 1 for running, stage, frac in seen)
    props = bpy.context.scene.wham_capture
    assert not props.job_running and props.tracks_file and jobs.active_job() is None
    assert driver.reports[-1] == ({'WARNING'}, "Nobody was tracked in this clip (a person must be visible for a while)")


def test_escape_in_the_modal_loop_cancels_within_a_second(tmp_path):
    clip = support.write_clip(tmp_path / "long.mp4", n_frames=300)
    bpy.ops.wham.import_clip(filepath=str(clip))
    props = bpy.context.scene.wham_capture
    before = support.scene_state(), support.props_state(props)
    driver = ModalDriver(bpy.types.WHAM_OT_track)
    # Esc once the job has reported tracking progress, so the press lands mid-stage on a fast
    # CPU as on a slow one (a fixed 2.0 s came after the end of the 2.4 s job on faster CPUs)
    result, seen, escaped = driver.run(
        bpy.context, escape_when=lambda props: props.job_running and props.job_stage == "track people"
        and props.job_progress > 0)
    assert escaped is not None, "the job never reported tracking progress"
    assert result == {'CANCELLED'} and time.monotonic() - escaped < 1.0 + 0.2
    assert driver.reports[-1][0] == {'WARNING'} and "cancelled" in driver.reports[-1][1]
    assert (support.scene_state(), support.props_state(props)) == before
    assert jobs.active_job() is None


@pytest.mark.parametrize("escape", [False, True])
def test_modal_preview_renders_frame_by_frame_and_esc_stops_it(tmp_path, escape):
    props = bpy.context.scene.wham_capture
    clip = support.write_clip(tmp_path / "walk.mp4")
    support.walk_results(str(clip)).save(tmp_path / "walk.npz")
    props.clip_path, props.results_file, props.with_mesh = str(clip), str(tmp_path / "walk.npz"), False
    assert bpy.ops.wham.bake() == {'FINISHED'}
    state = support.scene_state()
    out = tmp_path / "preview"
    driver = ModalDriver(bpy.types.WHAM_OT_render_preview, directory=str(out), resolution_percent=25,
                         frame_step=1, max_frames=0, write_png=True, write_mp4=False)
    result, seen, _ = driver.run(bpy.context, escape_when=(lambda props: True) if escape else None)
    assert support.scene_state() == state and jobs.active_job() is None
    if escape:
        assert result == {'CANCELLED'} and not out.exists()
    else:
        assert result == {'FINISHED'} and len(list(out.glob("frame_*.png"))) == support.N_FRAMES
        assert any(running and 0 < frac < 1 for running, _, frac in seen)
