"""The pipeline engine: stages, keys, the store, the runner. Knows nothing of drones."""

from tubenerf_flow.flow.api import Artifact, Context, InputFile, QualityError, StageError

__all__ = ["Artifact", "Context", "InputFile", "QualityError", "StageError"]
