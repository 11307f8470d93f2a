"""The XM430 servo emulator, driven through the real dynamixel_sdk on a pty."""

from __future__ import annotations

import math
import time

import dynamixel_sdk as sdk
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handcli.devices import servo_emulator as se
from handcli.devices.servo_emulator import (
    CURRENT_UNIT_A,
    RAD_PER_TICK,
    EmulatedBus,
    MotorPlantParams,
    PacketParser,
    ServoEmulator,
    ServoPlant,
    build_packet,
    crc16,
    stuff,
    unstuff,
)

PH = sdk.PacketHandler(2.0)
pytestmark = pytest.mark.usefixtures("sdk_reply_timeout")  # conftest.py


@pytest.fixture
def bus():
    with EmulatedBus([1, 2, 3]) as b:
        yield b
    assert b.error is None


@pytest.fixture
def port(bus):
    p = sdk.PortHandler(bus.port_path)
    assert p.setBaudRate(1000000)
    yield p
    p.closePort()


# --- packet helpers against the SDK's own implementation (independent oracle) ---


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=0, max_size=64))
def test_crc16_matches_sdk(data):
    assert crc16(data) == PH.updateCRC(0, list(data), len(data))


def test_crc16_known_value():
    # the ping example of the ROBOTIS Protocol 2.0 manual: FF FF FD 00 01 03 00 01 -> CRC 19 4E
    assert crc16(bytes([0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x01])) == 0x4E19


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from([0xFF, 0xFD, 0x00, 0x55]), min_size=0, max_size=40))
def test_stuffing_round_trip_and_matches_sdk(body_list):
    body = bytes([0x03, *body_list])  # an instruction byte then parameters
    stuffed = stuff(body)
    assert unstuff(stuffed) == body
    assert b"\xff\xff\xfd\xfd" in stuffed or b"\xff\xff\xfd" not in body
    # the SDK stuffs a whole packet in place; compare the body part
    n = len(body) + 2
    pkt = [0xFF, 0xFF, 0xFD, 0x00, 0x01, n & 0xFF, n >> 8, *body, 0, 0]
    out = PH.addStuffing(pkt)
    assert bytes(out[7:-2]) == stuffed


def test_parser_handles_garbage_split_and_bad_crc():
    good = build_packet(5, 0x02, bytes([132, 0, 4, 0]))
    bad = build_packet(6, 0x01, b"", corrupt_crc=True)
    stream = b"\x00\x12\xff" + good + bad
    parser = PacketParser()
    got = []
    for k in range(0, len(stream), 3):  # fed in small pieces
        got += parser.feed(stream[k: k + 3])
    assert [(p.motor_id, p.instruction, p.params, p.crc_ok) for p in got] == [
        (5, 0x02, bytes([132, 0, 4, 0]), True), (6, 0x01, b"", False)]


# --- instructions through the SDK ---


def test_ping_read_write(bus, port):
    model, result, error = PH.ping(port, 2)
    assert (model, result, error) == (1020, sdk.COMM_SUCCESS, 0)
    assert PH.ping(port, 9)[1] == sdk.COMM_RX_TIMEOUT  # nobody there
    assert PH.read1ByteTxRx(port, 3, 7) == (3, sdk.COMM_SUCCESS, 0)  # ID
    assert PH.read2ByteTxRx(port, 1, 0)[0] == 1020
    pos, result, _ = PH.read4ByteTxRx(port, 1, 132)
    assert result == sdk.COMM_SUCCESS and pos == round(math.pi / RAD_PER_TICK)
    assert PH.write1ByteTxRx(port, 1, 11, 5) == (sdk.COMM_SUCCESS, 0)
    assert PH.read1ByteTxRx(port, 1, 11)[0] == 5
    assert bus.servo(1).mode == 5


def test_eeprom_needs_torque_off_and_read_only(bus, port):
    assert PH.write1ByteTxRx(port, 2, 64, 1) == (sdk.COMM_SUCCESS, 0)
    assert PH.write1ByteTxRx(port, 2, 11, 5) == (sdk.COMM_SUCCESS, se.ERR_ACCESS)
    assert PH.write2ByteTxRx(port, 2, 38, 300) == (sdk.COMM_SUCCESS, se.ERR_ACCESS)
    assert bus.servo(2).mode == 3
    assert PH.write4ByteTxRx(port, 2, 132, 7) == (sdk.COMM_SUCCESS, se.ERR_ACCESS)
    assert PH.read1ByteTxRx(port, 2, 200)[2] == se.ERR_ACCESS  # beyond the table
    assert PH.write1ByteTxRx(port, 2, 64, 0) == (sdk.COMM_SUCCESS, 0)
    assert PH.write2ByteTxRx(port, 2, 38, 300) == (sdk.COMM_SUCCESS, 0)
    # Goal Current above Current Limit: data limit error
    assert PH.write2ByteTxRx(port, 2, 102, 301)[1] == se.ERR_DATA_LIMIT
    assert PH.write2ByteTxRx(port, 2, 102, 300) == (sdk.COMM_SUCCESS, 0)


def test_byte_stuffing_through_the_sdk(bus, port):
    # 0x00FDFFFF is FF FF FD 00 on the wire in both directions
    value = 0x00FDFFFF
    assert PH.write4ByteTxRx(port, 3, 112, value) == (sdk.COMM_SUCCESS, 0)
    assert bus.servo(3).get(112, 4) == value
    assert PH.read4ByteTxRx(port, 3, 112) == (value, sdk.COMM_SUCCESS, 0)


def test_sync_write_sync_read_bulk(bus, port):
    for i in (1, 2, 3):
        PH.write1ByteTxRx(port, i, 64, 1)
    gsw = sdk.GroupSyncWrite(port, PH, 116, 4)
    goals = {1: 2000, 2: 2100, 3: 2200}
    for i, g in goals.items():
        assert gsw.addParam(i, list(g.to_bytes(4, "little")))
    assert gsw.txPacket() == sdk.COMM_SUCCESS
    deadline = time.monotonic() + 30.0  # generous: the loop ends once the servos are there
    gsr = sdk.GroupSyncRead(port, PH, 132, 4)
    for i in goals:
        gsr.addParam(i)
    while time.monotonic() < deadline:
        assert gsr.txRxPacket() == sdk.COMM_SUCCESS
        if all(gsr.getData(i, 132, 4) == g for i, g in goals.items()):
            break
    assert {i: gsr.getData(i, 132, 4) for i in goals} == goals
    assert {i: bus.servo(i).goal_ticks for i in goals} == goals
    gbr = sdk.GroupBulkRead(port, PH)
    assert gbr.addParam(1, 0, 2) and gbr.addParam(3, 132, 4)
    assert gbr.txRxPacket() == sdk.COMM_SUCCESS
    assert gbr.getData(1, 0, 2) == 1020 and gbr.getData(3, 132, 4) == 2200
    gbw = sdk.GroupBulkWrite(port, PH)
    gbw.addParam(2, 65, 1, [1])
    gbw.addParam(3, 116, 4, list((2300).to_bytes(4, "little")))
    assert gbw.txPacket() == sdk.COMM_SUCCESS
    PH.ping(port, 1)  # the broadcast has no reply: sync with a round trip
    assert bus.servo(2).get(65, 1) == 1 and bus.servo(3).goal_ticks == 2300


def test_torque_on_holds_present_position(bus, port):
    PH.write4ByteTxRx(port, 1, 116, 3000)  # goal set while torque is off: no motion
    time.sleep(0.05)
    assert PH.read4ByteTxRx(port, 1, 132)[0] == 2048
    PH.write1ByteTxRx(port, 1, 64, 1)
    assert bus.servo(1).goal_ticks == 2048


def test_status_return_level(bus, port):
    PH.write1ByteTxRx(port, 2, 68, 1)  # replies to ping and read only (this write's is sent)
    assert PH.write1ByteTxRx(port, 2, 65, 1)[0] == sdk.COMM_RX_TIMEOUT
    assert bus.servo(2).get(65, 1) == 1  # executed all the same
    assert PH.read1ByteTxRx(port, 2, 65)[:2] == (1, sdk.COMM_SUCCESS)


# --- faults ---


def test_silence_for_n_packets_then_back(bus, port):
    bus.silence(2, packets=2)
    assert PH.ping(port, 2)[1] == sdk.COMM_RX_TIMEOUT
    assert PH.write1ByteTxRx(port, 2, 65, 1)[0] == sdk.COMM_RX_TIMEOUT
    assert bus.servo(2).get(65, 1) == 0  # a silent servo does not execute either
    assert PH.ping(port, 2)[1] == sdk.COMM_SUCCESS


def test_silence_forever_and_clear(bus, port):
    bus.silence(3)
    for _ in range(3):
        assert PH.ping(port, 3)[1] == sdk.COMM_RX_TIMEOUT
    assert PH.ping(port, 1)[1] == sdk.COMM_SUCCESS
    bus.clear_faults()
    assert PH.ping(port, 3)[1] == sdk.COMM_SUCCESS


def test_corrupt_crc(bus, port):
    bus.corrupt(1, packets=1)
    assert PH.read4ByteTxRx(port, 1, 132)[1] == sdk.COMM_RX_CORRUPT
    assert PH.read4ByteTxRx(port, 1, 132)[1] == sdk.COMM_SUCCESS


def test_bad_crc_from_the_host_gets_crc_error():
    emu = ServoEmulator([4])
    replies = emu.handle_bytes(build_packet(4, 0x01, corrupt_crc=True), PacketParser())
    assert len(replies) == 1 and replies[0][8] == se.ERR_CRC


def test_hardware_alert_bits_shutdown_and_reboot(bus, port):
    PH.write1ByteTxRx(port, 2, 64, 1)
    bus.hardware_alert(2, "input voltage")  # not a shutdown bit: torque stays on
    status = PH.read1ByteTxRx(port, 2, 70)
    assert status == (0x01, sdk.COMM_SUCCESS, 0x80)
    assert bus.servo(2).torque_on
    bus.hardware_alert(2, "overload", "overheating", "electrical shock")
    bits, _, err = PH.read1ByteTxRx(port, 2, 70)
    assert bits == (1 << 0) | (1 << 5) | (1 << 2) | (1 << 4) and err == 0x80
    assert not bus.servo(2).torque_on and PH.read1ByteTxRx(port, 2, 146)[0] > 80
    assert PH.write1ByteTxRx(port, 2, 64, 1) == (sdk.COMM_SUCCESS, 0x80 | se.ERR_RESULT_FAIL)
    assert PH.ping(port, 1)[2] == 0  # the others are fine
    assert PH.reboot(port, 2) == (sdk.COMM_SUCCESS, 0x80)
    assert PH.read1ByteTxRx(port, 2, 70) == (0, sdk.COMM_SUCCESS, 0)
    with pytest.raises(KeyError):
        bus.hardware_alert(2, "gremlins")


# --- physics ---


def test_servo_plant_first_order_max_speed_and_tendon_current():
    plant = ServoPlant({1: MotorPlantParams(0.0, 0.5, 1, 2.0),
                        2: MotorPlantParams(0.0, -0.5, -1, 2.0)}, max_speed_rad_s=4.0,
                       damping_A_per_rad_s=0.0)
    plant.command({1: 1.0, 2: -1.0})
    plant.advance(0.1)
    assert plant.present(1)[0] == pytest.approx(0.4)  # at max speed
    assert plant.present(1)[1] == pytest.approx(4.0)
    for _ in range(200):
        plant.advance(0.01)
    x1, v1, i1 = plant.present(1)
    x2, _v2, i2 = plant.present(2)
    assert x1 == pytest.approx(1.0, abs=1e-6) and abs(v1) < 1e-3
    assert i1 == pytest.approx(2.0 * 0.5, abs=1e-5)  # stiffness * depth past taut
    assert x2 == pytest.approx(-1.0, abs=1e-6) and i2 == pytest.approx(-1.0, abs=1e-5)
    plant.command({1: 0.2})
    for _ in range(100):
        plant.advance(0.01)
    assert plant.present(1)[2] == pytest.approx(0.0)  # slack again


def test_current_based_position_mode_stalls_where_load_reaches_limit(rng):
    for _ in range(3):
        taut = float(np.pi + rng.uniform(0.1, 0.5))
        k = float(rng.uniform(1.0, 4.0))
        limit_units = int(rng.integers(60, 200))
        plant = ServoPlant({7: MotorPlantParams(np.pi, taut, 1, k)}, damping_A_per_rad_s=0.0)
        t = [0.0]
        emu = ServoEmulator([7], plant, clock=lambda t=t: t[0])
        parser = PacketParser()

        def send(ins, params, emu=emu, parser=parser):
            return emu.handle_bytes(build_packet(7, ins, params), parser)

        send(3, bytes([11, 0, 5]))
        send(3, bytes([38, 0]) + limit_units.to_bytes(2, "little"))
        send(3, bytes([102, 0]) + limit_units.to_bytes(2, "little"))
        send(3, bytes([64, 0, 1]))
        send(3, bytes([116, 0]) + (4000).to_bytes(4, "little"))  # far past the tendon
        for _ in range(300):
            t[0] += 0.01
            emu.tick()
        limit = limit_units * CURRENT_UNIT_A
        s = emu.servos[7]
        expected = taut + limit / k
        assert s.present_ticks * RAD_PER_TICK == pytest.approx(expected, abs=8 * RAD_PER_TICK)
        assert s.get(126, 2, signed=True) * CURRENT_UNIT_A <= limit + 1e-9
        # opening again is not blocked by the stall
        send(3, bytes([116, 0]) + (2048).to_bytes(4, "little"))
        for _ in range(200):
            t[0] += 0.01
            emu.tick()
        assert s.present_ticks == 2048


def test_bus_stops_cleanly_and_frees_the_pty():
    b = EmulatedBus([1]).start()
    path = b.port_path
    assert se.running_bus(path) is b
    p = sdk.PortHandler(path)
    assert p.openPort() and PH.ping(p, 1)[1] == sdk.COMM_SUCCESS
    p.closePort()
    b.stop()
    b.stop()  # idempotent
    assert se.running_bus(path) is None and b.error is None
