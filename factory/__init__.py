"""The grasp dataset factory: regenerates Dex-Net 2.0-style grasping datasets and trains GQ-CNN on them."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("grasp-factory")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"
