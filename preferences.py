"""Add-on preferences: model paths, device, where the engine runs, cache folder.

Read them once in an operator (``get_preferences(context)``) and pass the values on; core and
engine code never look preferences up by the add-on's name.
"""
import importlib.util

import bpy
from bpy.props import EnumProperty, StringProperty
from bpy.types import AddonPreferences

ENGINE_ITEMS = (
    ("AUTO", "Automatic", "In a worker process of the engine Install Engine set up; without it, of Blender's "
     "Python when torch, OpenCV and MediaPipe import there, else of the external Python below (a crash in "
     "the engine never takes Blender down)"),
    ("INTERNAL", "Blender's Python (thread)", "Run the engine in a worker thread inside Blender "
     "(no protection against native crashes; for debugging)"),
    ("EXTERNAL", "External Python", "Run the engine as a subprocess of the Python below "
     "(empty: the one Install Engine set up)"),
)


_DEVICE_ITEMS: list = []  # filled once: asking torch about CUDA on every redraw would be slow


def _device_items(self, context):
    """CPU, plus CUDA when torch in this Python sees a GPU (Blender needs the list kept alive)."""
    if not _DEVICE_ITEMS:
        _DEVICE_ITEMS.append(("cpu", "CPU", "Run the networks on the processor"))
        if importlib.util.find_spec("torch") is not None:
            import torch  # only when it is installed here; registration does not need it

            if torch.cuda.is_available():
                _DEVICE_ITEMS.append(("cuda", "CUDA", f"Run the networks on {torch.cuda.get_device_name(0)}"))
    return _DEVICE_ITEMS


def _engine_inputs_changed(self, context):
    """SMPL folder, checkpoint or device changed: every scene's solve (and later steps) may be stale."""
    from .core.jobs.settings import refresh_scene_states

    for scene in bpy.data.scenes:
        refresh_scene_states(scene, self)


class WHAM_AddonPreferences(AddonPreferences):
    """Paths and engine options of WHAM Capture."""

    bl_idname = __package__

    smpl_dir: StringProperty(name="SMPL Model Folder", subtype='DIR_PATH',
                             description="Folder with SMPL_NEUTRAL.pkl and WHAM's J_regressor_*.npy "
                             "(optional: without it the default skeleton is used)", update=_engine_inputs_changed)
    checkpoint: StringProperty(name="WHAM Checkpoint", subtype='FILE_PATH',
                               description="Official WHAM weights (wham_vit_w_3dpw.pth.tar); optional",
                               update=_engine_inputs_changed)
    detector_dir: StringProperty(name="Detector Models", subtype='DIR_PATH',
                                 description="Optional folder with extra person-detector models")
    device: EnumProperty(name="Device", items=_device_items,
                         description="Where the networks run (CUDA appears when torch sees a GPU)",
                         update=_engine_inputs_changed)
    engine_mode: EnumProperty(name="Run Engine", items=ENGINE_ITEMS, default='AUTO')
    python_path: StringProperty(name="External Python", subtype='FILE_PATH',
                                description="Python with the engine's packages (empty: the one Install Engine "
                                "set up)")
    engine_wheels_dir: StringProperty(name="Offline Wheels", subtype='DIR_PATH',
                                      description="Install Engine from this folder of wheels (pip --no-index "
                                      "--find-links), for machines without access to the package index")
    cache_dir: StringProperty(name="Cache Folder", subtype='DIR_PATH',
                              description="Where stage results are kept (empty = the extension's user folder)")
    open_model: StringProperty(name="Trained Open Model", subtype='FILE_PATH', update=_engine_inputs_changed,
                               description="Open WHAM weights trained on your library (MODEL.pt, its .json next to "
                               "it); empty = the shipped ones")
    train_bvh_dir: StringProperty(name="BVH Library", subtype='DIR_PATH',
                                  description="Folder of BVH files (CMU/iClone joint names) to train the open model on")
    train_output: StringProperty(name="Trained Model File", subtype='FILE_PATH',
                                 description="Where training writes MODEL.pt (empty = open_wham_trained.pt in the "
                                 "library folder)")

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        col = layout.column(heading="Models")
        col.prop(self, "smpl_dir")
        col.prop(self, "checkpoint")
        col.prop(self, "detector_dir")
        draw_engine_install(layout, context, self)
        col = layout.column(heading="Engine")
        col.prop(self, "device")
        col.prop(self, "engine_mode")
        sub = col.column()
        sub.active = self.engine_mode != 'INTERNAL'
        sub.prop(self, "python_path")
        col.prop(self, "cache_dir")
        col = layout.column(heading="Training")
        col.prop(self, "open_model")
        from .core.jobs.job import training_available

        if training_available():   # the extension zip leaves the trainer out: no button that cannot work
            col.prop(self, "train_bvh_dir")
            col.prop(self, "train_output")
            col.operator("wham.train_library", icon='ARMATURE_DATA')
        else:
            col.label(text="Training ships with the source checkout (python -m wham_blender train)", icon='INFO')
        layout.operator("wham.check_setup", icon='CHECKMARK')
        draw_setup_checks(layout, context.scene.wham_capture if context.scene else None)


def draw_engine_install(layout, context, prefs) -> None:
    """The engine's environment: where it is, its state, Install / Update / Remove, the running install."""
    from .core.jobs import engine_env
    from .core.jobs import job as jobs

    box = layout.box()
    env = engine_env.engine_env()
    running = jobs.active_job()
    installing = isinstance(running, engine_env.EngineInstallJob) and not running.finished
    if installing:
        status = running.poll()
        box.progress(factor=status.fraction, type='BAR', text=f"{status.stage or 'starting'} {status.message}".strip())
        box.operator("wham.cancel", text="Cancel Install", icon='CANCEL')
    else:
        state = env.state()
        box.label(text=engine_env.status_line(env), icon='CHECKMARK' if state == "CURRENT" else 'INFO')
        row = box.row()
        if state in ("NONE", "INCOMPLETE"):
            row.operator("wham.install_engine", text="Install Engine" if state == "NONE" else "Resume Install",
                         icon='IMPORT')
        else:
            op = row.operator("wham.install_engine", text="Update Engine", icon='FILE_REFRESH')
            op.update = state == "CURRENT"
        if state != "NONE":
            row.operator("wham.remove_engine", text="Remove", icon='TRASH')
    box.prop(prefs, "engine_wheels_dir")
    if env.log.is_file():
        box.label(text=f"Log: {env.log}", icon='TEXT')


def draw_setup_checks(layout, props) -> None:
    """List the last "Check setup" result: what is found, what is missing and the fix."""
    if props is None or not len(props.setup_checks):
        return
    box = layout.box()
    for check in props.setup_checks:
        row = box.row()
        row.label(text=f"{check.name}: {check.detail}", icon='CHECKMARK' if check.ok else 'ERROR')
        if not check.ok and check.fix:
            box.label(text=f"    Fix: {check.fix}")


def get_preferences(context=None):
    """This add-on's preferences (None when the add-on is not enabled through Blender)."""
    context = context or bpy.context
    addon = context.preferences.addons.get(__package__)
    return addon.preferences if addon is not None else None


CLASSES = (WHAM_AddonPreferences,)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
