"""Typed errors. Each names the file, the field and the reason, and carries a stable reason `code`.

The `code` is what per-item loops record as a skip reason in a stage manifest, so it must stay stable
across releases; the message is for people and says what to do next where that is known.
"""

from __future__ import annotations

from pathlib import Path


class SocnavError(Exception):
    """Base of every error this library raises on purpose.

    Args:
        path: the file or folder concerned (None when there is none).
        field: the field, key, topic or column concerned (None when the whole item is concerned).
        reason: what is wrong, in words.
        hint: what the user can do about it (optional).
    """

    code = "error"
    exit_code = 1

    def __init__(
        self, path: str | Path | None, field: str | None, reason: str, hint: str | None = None
    ) -> None:
        self.path = str(path) if path is not None else None
        self.field = field
        self.reason = reason
        self.hint = hint
        super().__init__(self._message())

    def _message(self) -> str:
        if self.path is None and self.field is None:
            msg = self.reason
        else:
            where = self.path or "<input>"
            if self.field:
                where += f" [{self.field}]"
            msg = f"{where}: {self.reason}"
        if self.hint:
            msg += f" ({self.hint})"
        return msg

    def __reduce__(self):  # keep errors picklable across process-pool boundaries
        return (self.__class__, (self.path, self.field, self.reason, self.hint))


class ConfigError(SocnavError):
    """A config field has an invalid value or an unknown preset was named."""

    code = "bad_config"
    exit_code = 2

    def _message(self) -> str:
        if self.path is None and self.field is not None:  # a field of the stage config, not of a file
            return f"config [{self.field}]: {self.reason}" + (f" ({self.hint})" if self.hint else "")
        return super()._message()


class SchemaError(SocnavError):
    """A record does not match its JSON Schema."""

    code = "schema_violation"


class EpisodeError(SocnavError):
    """An Episode folder is missing, malformed or inconsistent."""

    code = "bad_episode"


class FrameError(EpisodeError):
    """A frame of an Episode cannot be used: unreadable, not a JPEG, truncated or corrupt."""

    code = "bad_frame"


class FrameSizeError(FrameError):
    """A frame's size (from its JPEG header) is not the Episode camera's width x height."""

    code = "frame_size_mismatch"
    size: tuple[int, int] | None = None  # the frame's (width, height), where known


class FrameOutsideError(FrameError):
    """A frame path resolves outside its Episode folder (a symlink out of it): its bytes are not read."""

    code = "frame_outside_episode"


class InterpolationError(SocnavError):
    """A pose was asked for at a time the pose track cannot answer (gap or outside its span)."""

    code = "no_pose"


class ShardError(SocnavError):
    """A shard file cannot be written or read."""

    code = "bad_shard"


class OutputExistsError(SocnavError):
    """The output folder exists with a different config or inputs and `overwrite` was not given."""

    code = "output_exists"
    exit_code = 3


class OutputLockedError(SocnavError):
    """Another run holds the lock of the output folder (two runs into one `--out` at once)."""

    code = "output_locked"
    exit_code = 5


class UnsafeOutputError(SocnavError):
    """The output would replace or mix with user data: it is, holds or lies inside an input, or is a
    folder that no socnav stage wrote. Never overridden by `overwrite`."""

    code = "unsafe_output"
    exit_code = 3


class NoSamplesError(SocnavError):
    """A sample-building run produced no sample at all; the message names the causes, by count."""

    code = "no_samples"


class EngineError(SocnavError):
    """The execution engine cannot run: Ray not installed, the cluster unreachable."""

    code = "engine_error"


class NotASamplesDatasetError(SocnavError):
    """The folder is not a point-goal samples dataset (no build_samples manifest of that kind)."""

    code = "not_a_samples_dataset"


class ValidationFailed(SocnavError):
    """`validate` found problems; `problems` holds every one of them."""

    code = "validation_failed"
    exit_code = 4

    def __init__(self, path: str | Path, problems: list) -> None:  # noqa: D107
        self.problems = problems
        super().__init__(path, None, f"{len(problems)} problem(s) found")

    def __reduce__(self):
        return (self.__class__, (self.path, self.problems))


class LogError(SocnavError):
    """A robot log (bag, MCAP, HDF5, teleop folder) cannot be converted; subclasses say why."""

    code = "bad_log"


class CorruptLogError(LogError):
    """The log is truncated, corrupt or not the format its name says."""

    code = "corrupt_log"


class EmptyLogError(LogError):
    """The log opens but holds no messages (or none on the topics asked for)."""

    code = "empty_log"


class MissingTopicError(LogError):
    """No topic for a role (pose, image) exists, or several match and none was chosen."""

    code = "missing_topic"


class UnknownMessageTypeError(LogError):
    """A topic's message type (or an image encoding) is not one the converter reads."""

    code = "unknown_msgtype"


class ZeroMotionError(LogError):
    """The recording's poses never move: nothing to learn navigation from."""

    code = "zero_motion"


class MapError(SocnavError):
    """A map, legend, road network or scenario file is malformed."""

    code = "bad_map"


class SceneError(SocnavError):
    """A render scene cannot be built: a mesh file with no faces or that trimesh cannot read, a sidecar
    transform that is not rigid, inconsistent scene arrays."""

    code = "bad_scene"


class VideoError(SocnavError):
    """A video cannot be opened or decoded (missing, not a video, truncated, no frames)."""

    code = "bad_video"


class ScaleDisagreementError(SocnavError):
    """The metric-scale estimates of a video (ground plane, metric depth, walking speed) disagree."""

    code = "scale_disagreement"


class QualityCheckError(SocnavError):
    """Every SfM model of a video failed the geometric quality checks, retries included."""

    code = "failed_quality_checks"


class TrajectoryError(SocnavError):
    """A planned trajectory cannot be rendered or read (render_views)."""

    code = "bad_trajectory"


class OutsideSceneError(TrajectoryError):
    """A trajectory leaves the scene it is rendered in."""

    code = "outside_scene"


class InsideGeometryError(TrajectoryError):
    """Every frame of a trajectory has the camera inside geometry."""

    code = "inside_geometry"
