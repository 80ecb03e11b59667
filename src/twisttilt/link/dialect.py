"""The MAVLink dialect of the endpoint: pymavlink's mavgen run on the message definitions shipped in
``link/data/mavlink/`` (``common.xml`` of mavlink/mavlink, see its SOURCE.md), not pymavlink's own pre-built
``common``, whose SET_ATTITUDE_TARGET lacks the ``thrust_body`` extension.

Generated once per definitions (0.4 s) into a cache folder (``$TWISTTILT_CACHE`` or ``~/.cache/twisttilt``),
named by the definitions' SHA-256, written atomically; later imports load the cached module.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import io
import os
import sys
import tempfile
from pathlib import Path
from types import ModuleType

DEFINITIONS = Path(__file__).resolve().parent / "data" / "mavlink"
MODULE_NAME = "twisttilt_mavlink_common"


def cache_dir() -> Path:
    """Return the folder generated dialects are kept in."""
    root = os.environ.get("TWISTTILT_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "twisttilt"


def definitions_digest() -> str:
    """Return the SHA-256 (hex, 16 digits) of the shipped definitions and the pymavlink version generating them."""
    import pymavlink

    h = hashlib.sha256(getattr(pymavlink, "__version__", "").encode())
    for name in ("common.xml", "standard.xml", "minimal.xml"):
        h.update((DEFINITIONS / name).read_bytes())
    return h.hexdigest()[:16]


def generate(target: Path) -> None:
    """Run mavgen (MAVLink 2, Python 3) on the shipped ``common.xml`` into ``target`` (a .py file), atomically."""
    from pymavlink.generator import mavgen

    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        out = Path(tmp) / target.name
        opts = mavgen.Opts(str(out), wire_protocol="2.0", language="Python3", validate=False)
        with contextlib.redirect_stdout(io.StringIO()):  # mavgen prints what it generates
            ok = mavgen.mavgen(opts, [str(DEFINITIONS / "common.xml")])
        if not ok or not out.exists():
            raise RuntimeError(f"mavgen could not generate the dialect from {DEFINITIONS / 'common.xml'}")
        os.replace(out, target)


def dialect() -> ModuleType:
    """Return the generated dialect module (generating it on first use); the same module on every call."""
    if MODULE_NAME in sys.modules:
        return sys.modules[MODULE_NAME]
    target = cache_dir() / f"mavlink-{definitions_digest()}" / f"{MODULE_NAME}.py"
    if not target.exists():
        generate(target)
    spec = importlib.util.spec_from_file_location(MODULE_NAME, target)
    module = importlib.util.module_from_spec(spec)
    sys.modules[MODULE_NAME] = module
    spec.loader.exec_module(module)
    return module


def reset_parser(mav) -> None:
    """Drop ``mav``'s partial frame (pymavlink parses a byte stream; UDP delivers whole datagrams)."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = sys.modules[type(mav).__module__].HEADER_LEN_V1 + 2
    mav.have_prefix_error = False


def receive_datagrams(sock, mav, stats):
    """Yield ``(messages, address)`` for each datagram waiting on the non-blocking ``sock``, parsed by ``mav`` (a
    pymavlink ``MAVLink``). A datagram pymavlink cannot parse (it raises its own, struct and index errors on bad
    bytes) yields no messages, and one that leaves a partial frame has it dropped (a datagram is whole: the next
    one parses from its start); each counts once in ``stats.bad``."""
    while True:
        try:
            data, addr = sock.recvfrom(65535)
        except (BlockingIOError, InterruptedError):
            return
        try:
            messages = mav.parse_buffer(data) or []
        except Exception:
            stats.bad += 1
            messages = []
        if mav.buf_len():
            stats.bad += 1
            reset_parser(mav)
        yield messages, addr
