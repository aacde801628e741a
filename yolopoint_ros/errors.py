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
    """An input cannot be used: an image or camera description (encoding, size, intrinsics), a transform."""


class TransformError(YolopointError):
    """A transform cannot be looked up in the TF tree."""


class TransformUnavailableError(TransformError, LookupError):
    """Not yet: a frame has never been seen, or the two frames are not connected in the tree (yet)."""


class ExtrapolationError(TransformError):
    """The stamp lies outside the interval an edge of the chain holds: the buffer does not guess.

    `into_future`: newer than the newest sample (TF may still come); `before_first`: older than the first sample
    the edge ever received (TF can never give it); otherwise older than the oldest sample kept (cache too short).
    """

    def __init__(self, message: str, stamp_ns: int, oldest_ns: int, newest_ns: int, first_ns: int):
        super().__init__(message)
        self.stamp_ns, self.oldest_ns, self.newest_ns, self.first_ns = stamp_ns, oldest_ns, newest_ns, first_ns

    @property
    def into_future(self) -> bool:
        return self.stamp_ns > self.newest_ns

    @property
    def before_first(self) -> bool:
        return self.stamp_ns < self.first_ns
