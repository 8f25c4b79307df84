"""Cost of a 1 kHz control tick through the four simulated devices; emulated round trips.

Emulated: the I/O unit's command ACK and sample block, the CiA 402 drive's speed command
(RPDO -> next tick's TPDO2) and an SDO round trip.

Prints each number with its ratio to the bare Plant.step(1 ms) measured in the same run;
the last line is one JSON object. Target: a simulated bench second <= 50 ms of wall time.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

sys.path = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).parent.resolve()]

from bench import rig as rigmod  # noqa: E402
from drivers.cia402 import VELOCITY_ACTUAL, Cia402Motor  # noqa: E402
from sim.simulate import Plant  # noqa: E402


def _best(fn, reps: int = 5) -> float:  # type: ignore[no-untyped-def]
    best = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    plant = Plant()
    plant.command(motor_speed_rpm=1500.0)
    plant.step(0.001)
    base = _best(lambda: [plant.step(0.001) for _ in range(1000)])

    r = rigmod.load("sim")
    clock = r.clock
    r.valve.release()
    r.motor.enable()
    r.motor.set_speed_rpm(2000.0)

    def bench_second() -> None:
        t = clock.now_ns()
        for _ in range(1000):
            t += clock.tick_ns
            clock.wait_until(t)
            r.motor.read()
            r.motor.set_speed_rpm(2000.0)
            r.valve.sensed()
            r.encoder.read()
            r.torque_sensor.read()

    sim_s = _best(bench_second)
    r.close()

    # The I/O unit's figures with the analog motor (SET_DAC -> ACK), as before the CAN drive.
    text, src = rigmod.resolve("emulated")
    e = rigmod.build(
        rigmod.parse(text.replace('transport = "canopen"', 'transport = "analog"'), src)
    )
    e.valve.release()
    e.motor.enable()
    n = 200
    t0 = time.perf_counter()
    for k in range(n):
        e.motor.set_speed_rpm(1500.0 + k % 2)  # SET_DAC -> ACK
    cmd_rt = (time.perf_counter() - t0) / n
    assert e.hardware is not None
    samples = []
    for _ in range(n):
        t1 = time.perf_counter()
        e.clock.wait_until(e.clock.now_ns() + e.clock.tick_ns)  # emulator sends on the tick
        while True:
            e.service()
            if len(e.torque_sensor.read()):
                break
        samples.append(time.perf_counter() - t1)
    block_rt = sorted(samples)[n // 2]
    e.close()

    # The CiA 402 drive (the shipped emulated rig): RPDO target velocity -> the drive takes
    # it in the next tick -> that tick's TPDO2 read back; and one SDO upload (a confirmed
    # request/response through the emulator's thread).
    c = rigmod.load("emulated")
    m = c.motor
    assert isinstance(m, Cia402Motor)
    m.enable()
    can_rt, sdo_rt = [], []
    for k in range(n):
        t1 = time.perf_counter()
        m.set_speed_rpm(200.0 + k % 2)
        c.clock.wait_until(c.clock.now_ns() + c.clock.tick_ns)
        m.read()
        can_rt.append(time.perf_counter() - t1)
    tick = _best(lambda: c.clock.wait_until(c.clock.now_ns() + c.clock.tick_ns), 50)
    for _ in range(50):
        t1 = time.perf_counter()
        m._sdo_read(VELOCITY_ACTUAL, signed=True)
        sdo_rt.append(time.perf_counter() - t1)
    c.close()
    can_cmd = sorted(can_rt)[n // 2]
    sdo = sorted(sdo_rt)[len(sdo_rt) // 2]

    print(f"bare Plant.step(1 ms) x 1000:          {base * 1e3:7.2f} ms  (1.00)")
    print(
        f"sim rig, 1 bench second (4 devices):   {sim_s * 1e3:7.2f} ms  ({sim_s / base:.2f}x)"
        f"  target <= 50 ms: {'met' if sim_s <= 0.05 else 'NOT met'}"
    )
    print(f"emulated speed command round trip:     {cmd_rt * 1e6:7.1f} us  (analog, SET_DAC->ACK)")
    print(f"emulated tick -> sample block (median):{block_rt * 1e6:7.1f} us")
    print(
        f"CANopen speed command -> TPDO (median):{can_cmd * 1e6:7.1f} us  (RPDO, 1 tick "
        f"{tick * 1e6:.0f} us, TPDO2 read back)"
    )
    print(f"CANopen SDO upload round trip (median):{sdo * 1e6:7.1f} us")
    print(
        json.dumps(
            {
                "plant_1s_ms": round(base * 1e3, 3),
                "sim_bench_second_ms": round(sim_s * 1e3, 3),
                "sim_over_plant": round(sim_s / base, 3),
                "target_ms": 50.0,
                "emulated_command_rt_us": round(cmd_rt * 1e6, 1),
                "emulated_block_rt_us": round(block_rt * 1e6, 1),
                "canopen_speed_cmd_rt_us": round(can_cmd * 1e6, 1),
                "canopen_tick_us": round(tick * 1e6, 1),
                "canopen_sdo_rt_us": round(sdo * 1e6, 1),
            }
        )
    )


if __name__ == "__main__":
    main()
