"""The engine's errors: a handful of classes, each saying what the user must do.

Every failure a user can cause raises one of these with a one-line message that names the file or
option and the fix. The CLI prints it as ``error: <message>`` (exit 1); the add-on reports it in the
status bar. Nothing else needs to parse a traceback.

- ``InputError``: fix this input file or option (wrong format, shape, range, unreadable contents).
- ``MissingAssetError``: put this file where it belongs (a clip, a model, weights, a package).
- ``UnsafeFileError``: refused to read this file, because reading it could run code (a pickle that
  is not plain data).
- ``CaptureError``: this clip does not allow this step with these choices (nobody visible, the camera
  motion cannot be estimated, the engine process failed); try the advice in the message.
- ``ExportError``: the output cannot be written (folder, permissions, disk, exporter).
- ``BusyError``: another capture step is still running; wait or cancel it.
- ``CancelledError``: the user asked the running job to stop.
"""


class WhamError(Exception):
    """Base class of every error the engine raises on purpose."""


class InputError(WhamError, ValueError):
    """An input file or option is unusable (wrong format, wrong shape, out of range)."""


class MissingAssetError(WhamError, FileNotFoundError):
    """A file the user must supply (a clip, a model, a checkpoint) is not where it should be."""


class UnsafeFileError(InputError):
    """A file was refused because loading it could run code (a pickle that is not plain data)."""


class CaptureError(WhamError):
    """A stage cannot do its work on this clip with these choices (say why and what to try)."""


class ExportError(WhamError):
    """An output cannot be written (path, permissions, disk, the exporter itself)."""


class BusyError(WhamError):
    """Another capture step is still running."""


class CancelledError(WhamError):
    """The user asked the running job to stop."""
