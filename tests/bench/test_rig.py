"""Rig files: bad input names the file and key; `rig check` exits by the devices' verdict."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bench import rig as rigmod
from bench.cli import app

runner = CliRunner()

GOOD = """
[motor]
backend = "sim"
[valve]
backend = "sim"
[encoder]
backend = "sim"
[torque_sensor]
backend = "sim"
"""

HW_CAN = (
    GOOD.replace('"sim"', '"hardware"').replace(
        'backend = "hardware"\n[valve]', 'backend = "hardware"\ntransport = "canopen"\n[valve]'
    )
    + "[io_unit]\nport = '/dev/ttyACM0'\n"
)
EMU_CAN = GOOD.replace('"sim"', '"emulated"').replace(
    'backend = "emulated"\n[valve]', 'backend = "emulated"\ntransport = "canopen"\n[valve]'
)


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "r.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("text", "key"),
    [
        (GOOD.replace('backend = "sim"\n[valve]', 'backend = "simm"\n[valve]'), "motor.backend"),
        (GOOD.replace('"sim"', '"hardware"'), "io_unit.port"),
        (GOOD + "[io_unit]\nport='/dev/x'\n", None),
        (
            GOOD.replace('backend = "sim"\n[valve]', 'backend = "sim"\nnode_id = 200\n[valve]'),
            "motor.node_id",
        ),
        (GOOD.replace("[encoder]", "[encoder]\nspeed = 1"), "encoder.speed"),
        (HW_CAN, "motor.can_channel"),
        (
            HW_CAN.replace('transport = "canopen"', 'transport = "canopen"\ncan_channel = "can0"'),
            None,
        ),
        (
            HW_CAN.replace('transport = "canopen"', 'can_channel = "can0"\ncan_interface = "x"'),
            "motor.can_interface",
        ),
        (
            HW_CAN.replace('transport = "canopen"', 'can_channel = "can0"\nbitrate = 123'),
            "motor.bitrate",
        ),
        (
            EMU_CAN.replace(
                'transport = "canopen"', 'transport = "canopen"\ncan_interface = "pcan"'
            ),
            "motor.can_interface",
        ),
        (
            EMU_CAN.replace('transport = "canopen"', 'transport = "canopen"\nnode_id = 0'),
            "motor.node_id",
        ),
        (EMU_CAN, None),
        (GOOD.replace("[valve]\nbackend", "[valve]\nbackand"), "valve.backand"),
        (GOOD + "[io_unit]\nwatchdog_s = 0.0004\n", "io_unit.watchdog_s"),  # 0 ms on the wire
        ("[rig]\nloop_watchdog_s = 0.0\n" + GOOD, "rig.loop_watchdog_s"),
        ("[rig]\nloop_watchdog_s = 61\n" + GOOD, "rig.loop_watchdog_s"),
        ("[rig]\nloop_watchdog_s = 2.0\n" + GOOD, None),
        ('[rig]\npace = "yes"\n' + GOOD, "rig.pace"),  # no value taken by coercion
        (
            EMU_CAN.replace(
                'transport = "canopen"', 'transport = "canopen"\ncan_heartbeat_timeout_s = 0.005'
            ),
            "motor.can_heartbeat_timeout_s",
        ),
        ('[rig]\nseed = "7"\n' + GOOD, "rig.seed"),
        ('[plant]\nalignment = "sometimes"\n' + GOOD, "plant.alignment"),
        ("[rig]\nseed = -1\n" + GOOD, "rig.seed"),
        ('[plant]\nalignment = "random"\n' + GOOD, None),
        ("[calibration]\nrange_v = [0, 5]\n" + GOOD, None),  # integers are numbers
    ],
)
def test_bad_rig_names_file_and_key(tmp_path: Path, text: str, key: str | None) -> None:
    p = write(tmp_path, text)
    if key is None:  # a valid file: parses
        rigmod.parse(p.read_text(), str(p))
        return
    with pytest.raises(rigmod.RigFileError) as e:
        rigmod.parse(p.read_text(), str(p))
    assert f"{p}: {key}" in str(e.value)


def test_missing_file_names_it() -> None:
    with pytest.raises(rigmod.RigFileError, match=r"nope\.toml"):
        rigmod.load("nope.toml")


def test_rig_check_sim_passes_json() -> None:
    res = CliRunner().invoke(app, ["rig", "check", "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout.strip().splitlines()[-1])
    assert [d["device"] for d in data["devices"]] == ["valve", "motor", "encoder", "torque_sensor"]
    assert all(d["ok"] for d in data["devices"])


def test_rig_check_fails_when_a_device_fails(tmp_path: Path) -> None:
    p = write(
        tmp_path,
        GOOD.replace('[valve]\nbackend = "sim"', '[valve]\nbackend = "sim"\ndelay_s = 0.9'),
    )
    res = CliRunner().invoke(app, ["rig", "check", str(p), "--json"])
    assert res.exit_code == 1
    data = json.loads(res.stdout.strip().splitlines()[-1])
    assert data["devices"][0]["ok"] is False


def test_rig_check_bad_file_exit_2(tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["rig", "check", str(write(tmp_path, "[motor]\nbackend='x'"))])
    assert res.exit_code == 2


def test_rig_check_emulated_canopen_passes_json() -> None:
    res = CliRunner().invoke(app, ["rig", "check", "emulated", "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout.strip().splitlines()[-1])
    assert all(d["ok"] for d in data["devices"]), data


def test_shipped_rigs_are_the_rig_topology() -> None:
    for name in rigmod.SHIPPED:
        cfg = rigmod.parse(*rigmod.resolve(name))
        assert (cfg.plant.topology, cfg.plant.synchronizer, cfg.plant.gear) == (
            "rig",
            "unilateral",
            1,
        )
    assert rigmod.parse(*rigmod.resolve("emulated")).motor.transport == "canopen"


def test_emulated_analog_motor_still_works(tmp_path: Path) -> None:
    text, _ = rigmod.resolve("emulated")
    p = write(tmp_path, text.replace('transport = "canopen"', 'transport = "analog"'))
    with rigmod.load(p) as r:
        assert type(r.motor).__name__ == "AnalogMotorController"
        r.motor.enable()
        r.motor.set_speed_rpm(200.0)
        for _ in range(200):
            r.clock.wait_until(r.clock.now_ns() + r.clock.tick_ns)
            r.service()
        assert r.motor.read().speed_rpm > 100.0


@pytest.mark.parametrize(
    ("text", "expect"),
    [
        ("[rig]\ntick_s = 0.00103\n" + GOOD, "rig: tick_s = 0.00103: must be a whole number"),
        (
            GOOD.replace("[torque_sensor]", "[torque_sensor]\nsample_rate_hz = 3333.0"),
            "sample_rate_hz = 3333.0: must give a whole number of samples",
        ),
    ],
)
def test_values_the_simulated_devices_refuse_are_rig_file_errors(
    tmp_path: Path, text: str, expect: str
) -> None:
    # Valid on their own, refused with the rig's tick: a RigFileError (exit 2), not a
    # traceback.
    p = write(tmp_path, text)
    cfg = rigmod.parse(p.read_text(), str(p))
    with pytest.raises(rigmod.RigFileError) as e:
        rigmod.build(cfg, str(p), tmp_path)
    assert str(e.value).startswith(f"{p}: ") and expect in str(e.value)
    res = runner.invoke(app, ["rig", "check", str(p)])
    assert res.exit_code == 2 and "Traceback" not in res.output, res.output


def test_the_rigs_io_unit_keeps_its_heartbeat_while_the_can_drive_is_waited_for(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from drivers.iounit.unit import IoUnit

    calls: list[int] = []
    orig = IoUnit.keep_alive
    monkeypatch.setattr(IoUnit, "keep_alive", lambda self: (calls.append(1), orig(self))[1])
    rig = rigmod.build(*[rigmod.parse(*rigmod.resolve("emulated"))], "<emulated>")
    try:
        assert rig.io_unit is not None and rig.backends["motor"] == "emulated"
        calls.clear()
        rig.motor.enable()
        assert calls, "the drive's waits did not keep the I/O unit's heartbeat going"
    finally:
        rig.close()
