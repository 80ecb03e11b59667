"""twisttilt: simulation, control and identification of the twist-tilt over-actuated quadcopter."""

from twisttilt.vehicle import Vehicle, load_vehicle

__all__ = ["Vehicle", "__version__", "load_vehicle"]


def __getattr__(name: str) -> str:
    # __version__ is looked up on first use: importlib.metadata costs a tenth of the time `twisttilt --help` has.
    if name != "__version__":
        raise AttributeError(f"module 'twisttilt' has no attribute {name!r}")
    from importlib.metadata import PackageNotFoundError, version

    try:
        value = version("twisttilt")
    except PackageNotFoundError:  # running from a source tree without installation
        value = "0.0.0+unknown"
    globals()["__version__"] = value
    return value
