"""MAVLink 2 signing on the runtime's endpoint (``run --mavlink ... --signing-key FILE``): a ground station with
the key flies; unsigned and badly signed messages are refused, counted exactly, answered with nothing (not even
telemetry), and change nothing on the vehicle."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest
from test_mavlink import A, Client

pytestmark = pytest.mark.slow

KEY = bytes(range(32))
WRONG = bytes(range(1, 33))


def _silent_sends(c: Client) -> int:
    """Send three messages (parameter list, disarm, arm) without heartbeats; return how many."""
    c.m.mav.param_request_list_send(1, 1)
    c.m.mav.command_long_send(1, 1, A.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0)
    c.m.mav.command_long_send(1, 1, A.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    return 3


def test_only_signed_messages_are_obeyed(tmp_path):
    key_file = tmp_path / "key"
    key_file.write_text(KEY.hex() + "\n")
    os.chmod(key_file, 0o644)
    design = subprocess.run([sys.executable, "-m", "twisttilt", "run", "--scenario", "hover", "--fidelity",
                             "design", "--mavlink", "127.0.0.1:0", "--out", str(tmp_path / "x")],
                            capture_output=True, text=True, timeout=60)
    assert design.returncode == 2 and "from the ground" in design.stderr  # the design model has no floor
    bad = subprocess.run([sys.executable, "-m", "twisttilt", "run", "--scenario", "hover", "--fidelity", "multibody",
                          "--mavlink", "127.0.0.1:0", "--signing-key", str(key_file), "--out", str(tmp_path / "x")],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "chmod 600" in bad.stderr  # a key others can read is refused
    os.chmod(key_file, 0o600)
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "twisttilt", "run", "--scenario", "hover", "--fidelity",
                             "multibody",
                             "--mavlink", "127.0.0.1:0", "--signing-key", str(key_file), "--duration", "60",
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("mavlink endpoint on 127.0.0.1:"), (line, proc.stderr.read() if proc.poll() else "")
        port = int(line.rsplit(":", 1)[1])
        good = Client(port)
        good.m.setup_signing(KEY, sign_outgoing=True)
        hb = good.wait(lambda m: m.get_type() == "HEARTBEAT", 60, "a HEARTBEAT to the signed ground station")
        assert hb.get_signed() and hb.system_status == A.MAV_STATE_STANDBY

        unsigned = Client(port)
        unsigned.m.mav.srcSystem = 254
        wrong = Client(port)
        wrong.m.mav.srcSystem = 253
        wrong.m.setup_signing(WRONG, sign_outgoing=True)
        n_unsigned, n_wrong = _silent_sends(unsigned), _silent_sends(wrong)
        for c in (unsigned, wrong):
            assert list(c.pump(1.5, heartbeat=False)) == []  # no answer, no telemetry
        assert all(m.get_type() != "COMMAND_ACK" for m in good.pump(0.5))
        assert not good.latest["HEARTBEAT"].base_mode & A.MAV_MODE_FLAG_SAFETY_ARMED  # their arm did nothing

        assert good.command(A.MAV_CMD_COMPONENT_ARM_DISARM, 1) == A.MAV_RESULT_ACCEPTED
        good.wait(lambda m: m.get_type() == "HEARTBEAT" and m.base_mode & A.MAV_MODE_FLAG_SAFETY_ARMED, 3,
                  "an armed HEARTBEAT")
        # the unsigned and badly signed force-disarms change nothing either
        n_unsigned += _silent_sends(unsigned) - 1  # count the param list and the disarm; the arm ...
        n_wrong += _silent_sends(wrong) - 1
        n_unsigned, n_wrong = n_unsigned + 1, n_wrong + 1  # ... is refused all the same: counted
        good.wait(lambda m: m.get_type() == "HEARTBEAT", 2, "HEARTBEAT")
        for _ in good.pump(1.2):
            pass
        assert good.latest["HEARTBEAT"].base_mode & A.MAV_MODE_FLAG_SAFETY_ARMED
        assert good.command(A.MAV_CMD_COMPONENT_ARM_DISARM, 0) == A.MAV_RESULT_ACCEPTED
    finally:
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    doc = json.loads((out / "run.json").read_text())["mavlink"]
    assert doc["signing"] and doc["refused"] == {"unsigned": n_unsigned, "bad_signature": n_wrong}
    assert [a[1] for a in doc["acks"]] == [A.MAV_RESULT_ACCEPTED, A.MAV_RESULT_ACCEPTED]


def test_mavproxy_signs_with_a_passphrase_key(tmp_path):
    """docs/realtime.md's recipe: the key file is the SHA-256 of MAVProxy's passphrase; MAVProxy's console
    ``signing key PASSPHRASE`` then flies the signed endpoint (its unsigned messages before it are refused)."""
    import hashlib
    import importlib.util
    import time

    if importlib.util.find_spec("MAVProxy") is None:
        pytest.skip("MAVProxy is not installed (pip install 'twisttilt[clients]')")
    from test_mavlink_clients import MavProxy

    passphrase = "lab-passphrase-7"
    key_file = tmp_path / "tt.key"
    key_file.write_text(hashlib.sha256(passphrase.encode()).hexdigest() + "\n")
    os.chmod(key_file, 0o600)
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "twisttilt", "run", "--scenario", "hover", "--mavlink",
                             "127.0.0.1:0", "--signing-key", str(key_file), "--duration", "60", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    proxy = None
    try:
        line = proc.stdout.readline()
        assert line.startswith("mavlink endpoint on 127.0.0.1:"), (line, proc.stderr.read() if proc.poll() else "")
        proxy = MavProxy(int(line.rsplit(":", 1)[1]), tmp_path)
        time.sleep(1.0)  # its first heartbeats go out unsigned
        proxy.send(f"signing key {passphrase}")
        proxy.expect(r"Detected vehicle 1:1", 60)
        proxy.send("arm throttle")
        proxy.expect(r"COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED", 10)
    finally:
        if proxy is not None:
            proxy.close()
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    run = json.loads((out / "run.json").read_text())["mavlink"]
    assert run["refused"]["bad_signature"] == 0 and run["refused"]["unsigned"] > 0
    assert [400, 0] in run["acks"]  # MAV_CMD_COMPONENT_ARM_DISARM, ACCEPTED
