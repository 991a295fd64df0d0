"""Named errors: each bad input has its own type, so callers (and users) can tell them apart and
the CLI can turn expected failures into one-line messages instead of tracebacks."""


class AerialVLAError(Exception):
    """Base of every error this toolkit raises on purpose."""


class LayoutError(AerialVLAError, ValueError):
    """A file or folder does not follow the TravelUAV layout (missing, unparsable, wrong shape)."""


class FrameInputError(LayoutError):
    """One frame's input file cannot be used; `reason` is the ledger's reason code, `detail` names the file."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason, self.detail = reason, detail


class ConfigError(AerialVLAError, ValueError):
    """A curation config value is unknown or out of range."""


class OutPathError(ConfigError):
    """An output path cannot be the folder or file a command writes there (checked before any work)."""


class SettingsError(ConfigError):
    """An AirSim settings.json cannot be read or is not of AirSim's shape."""


class ManifestError(AerialVLAError, ValueError):
    """A run folder's manifest is missing, unparsable, incomplete or of another schema version."""


class RunTableError(ManifestError):
    """One of a run folder's tables (ledger.parquet, trajectories.parquet) is missing or unreadable."""


class ShardFormatError(AerialVLAError, ValueError):
    """A file is not a valid shard (unknown type, corrupt, truncated, wrong schema), or rows break the shard contract."""


class FrameIndexError(AerialVLAError, IndexError):
    """A frame index outside the rows a shard holds."""


class ExportError(AerialVLAError, ValueError):
    """A run cannot be exported (incomplete, failing `validate`, unknown split), or the output folder is unusable."""


class SimulatorError(AerialVLAError, RuntimeError):
    """The simulator refused a request the closed loop needs (an unknown asset, a bad camera)."""


class SimulatorUnreachable(SimulatorError):
    """No AirSim server answered at the address within the bounded wait."""


class SimulatorLost(SimulatorError):
    """The AirSim server stopped answering in the middle of an episode (it died or hung)."""


class EvalOutputError(AerialVLAError, ValueError):
    """An evaluation folder holds results of another configuration (replace them with --force)."""


class PolicyFailure(AerialVLAError, RuntimeError):
    """A policy raised while acting; the episode is marked `error` (not retried)."""
