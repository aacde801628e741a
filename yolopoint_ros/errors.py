"""The one exception hierarchy of the package: every message names the thing and the fix."""


class YolopointError(Exception):
    """Base class of every error this package raises on purpose."""


class CheckpointError(YolopointError):
    """A weights file is missing, truncated, unsafe or does not fit the network."""


class DatasetError(YolopointError):
    """A KITTI-format folder or file is missing or malformed."""


class BagError(YolopointError):
    """A rosbag2 cannot be read or written."""


class ConfigError(YolopointError):
    """A configuration value is out of range or of the wrong kind."""


class InputError(YolopointError):
    """An image or camera description cannot be used (encoding, size, intrinsics)."""
