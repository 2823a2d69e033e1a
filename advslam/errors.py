"""One base exception for the package, one subclass per module (evo's pattern).

Every message names the offending file, line or value and says what to do about it.
"""


class AdvslamError(Exception):
    """Base class of every error advslam raises on purpose."""


class DataError(AdvslamError):
    """A sequence directory, list file, image or groundtruth file is missing or malformed."""


class DownloadError(AdvslamError):
    """A dataset or model file could not be fetched or verified."""


class EvalError(AdvslamError):
    """Trajectories cannot be evaluated (empty, unsynchronizable, malformed)."""


class SlamError(AdvslamError):
    """The SLAM pipeline cannot run on the given input."""


class AttackError(AdvslamError):
    """An attack, surrogate or perturbation-bank parameter is invalid."""


class DetectError(AdvslamError):
    """An object detector cannot be loaded or run."""


class ConfigError(AdvslamError):
    """A parameter file or command-line option is invalid."""
