"""twisttilt: simulation, control and identification of the twist-tilt over-actuated quadcopter."""

from importlib.metadata import PackageNotFoundError, version

from twisttilt.vehicle import Vehicle, load_vehicle

try:
    __version__ = version("twisttilt")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

__all__ = ["Vehicle", "__version__", "load_vehicle"]
