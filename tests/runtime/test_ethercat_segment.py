"""The EtherCAT process-data layout (one data file, its hash, the ESI XML and SII generated from
it) and the simulated slave segment's datagrams, working counters, registers and AL state machine,
frame by frame in-process (no network: tests/runtime/test_ethercat_veth.py runs SOEM on it)."""

from __future__ import annotations

import json
import pathlib
import struct
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from hexapod_mjx.commands.ecat_sim import esi_file_name
from hexapod_mjx.params import HexapodParams
from hexapod_mjx.runtime import ethercat_layout as L
from hexapod_mjx.runtime import ethercat_sim as S
from hexapod_mjx.runtime.ethercat_backend import EthercatHardware

DOCS = pathlib.Path(__file__).resolve().parents[2] / "docs" / "ethercat"


def frame(*datagrams: tuple[int, int, int, bytes]) -> bytes:
    """An EtherCAT frame of (command, ADP or logical high word, ADO, data) datagrams."""
    body = b""
    for k, (command, adp, ado, data) in enumerate(datagrams):
        more = 0x8000 if k < len(datagrams) - 1 else 0
        body += struct.pack("<BBHHHH", command, k, adp, ado, len(data) | more, 0) + data + b"\0\0"
    header = b"\xff" * 6 + b"\x01\x01\x01\x01\x01\x01" + struct.pack(">H", S.ETHERTYPE)
    return header + struct.pack("<H", len(body) | 0x1000) + body


def answers(reply: bytes) -> list[tuple[int, bytes, int]]:
    """(ADP, data, working counter) of each datagram of a returned frame."""
    out = []
    for d in S.parse(reply):
        adp = struct.unpack_from("<H", reply, d.offset + 2)[0]
        data = reply[d.offset + 10 : d.offset + 10 + d.length]
        out.append((adp, data, struct.unpack_from("<H", reply, d.offset + 10 + d.length)[0]))
    return out


def one(segment: S.Segment, command: int, adp: int, ado: int, data: bytes) -> tuple[int, bytes, int]:
    return answers(segment.process(frame((command, adp, ado, data))))[0]


@pytest.fixture(scope="module")
def layout() -> L.Layout:
    return L.load_layout()


def test_layout_is_one_file_with_types_units_and_a_hash(layout, tmp_path):
    imu, motion = layout.slaves
    assert (imu.inputs.size, imu.outputs, motion.inputs.size, motion.outputs.size) == (20, None, 148, 38)
    assert motion.inputs.dtype["motor_counts"].base == np.dtype("<i4")  # typed, little-endian
    assert all(
        e.unit and e.scale > 0 for s in layout.slaves for p in (s.inputs, s.outputs) if p for e in p.entries
    )
    record = L.interface_record(layout)
    assert record["sha256"] == layout.sha256 == L.layout_sha256(json.loads(L.LAYOUT_FILE.read_text()))
    doc = json.loads(L.LAYOUT_FILE.read_text())
    doc["slaves"][1]["outputs"]["entries"][0]["scale"] = 0.01  # another layout: another hash
    (tmp_path / "other.json").write_text(json.dumps(doc))
    assert L.load_layout(tmp_path / "other.json").sha256 != layout.sha256
    with pytest.raises(
        ValueError, match="ethercat: the bundle's interface expects process-data layout sha256 0000"
    ):
        EthercatHardware("eth-x", expected_sha256="0" * 64)


def test_the_bundle_records_the_layout_and_refuses_another(
    thesis_bundle, tmp_path, edit_json, rehash, layout
):
    from hexapod_mjx.runtime import bundle as B

    assert thesis_bundle.interface["ethercat"] == L.interface_record(layout)
    import shutil

    copy = tmp_path / "b"
    shutil.copytree(thesis_bundle.path, copy)
    edit_json(copy, B.INTERFACE, lambda doc: doc["ethercat"]["slaves"][1].update(product_code=1))
    rehash(copy)
    with pytest.raises(
        ValueError,
        match=r"'ethercat' slave 2 \(FB1111 Motion\) product_code = 1, this runtime's process-data "
        r"layout \(hexapod-ethercat v1\) has 1213726722: the bundle was exported for another bus",
    ):
        B.load_bundle(copy)
    edit_json(copy, B.INTERFACE, lambda doc: doc["ethercat"].update(slaves=doc["ethercat"]["slaves"][:1]))
    rehash(copy)
    with pytest.raises(ValueError, match="'ethercat' slaves: 1 recorded, this runtime's .* has 2"):
        B.load_bundle(copy)
    edit_json(
        copy, B.INTERFACE, lambda doc: doc.update(ethercat={**L.interface_record(layout), "sha256": "0"})
    )
    rehash(copy)
    with pytest.raises(ValueError, match=f"'ethercat' sha256 = '0', this runtime's .* has '{layout.sha256}'"):
        B.load_bundle(copy)


def test_esi_files_are_generated_from_the_layout(layout):
    for slave in layout.slaves:
        text = L.esi_xml(layout, slave)
        assert (DOCS / esi_file_name(slave)).read_text(encoding="utf-8") == text, "regenerate docs/ethercat"
        device = ET.fromstring(text).find("Descriptions/Devices/Device")
        assert int(device.find("Type").get("ProductCode")[2:], 16) == slave.product_code
        for tag, pdo in (("TxPdo", slave.inputs), ("RxPdo", slave.outputs)):
            bits = sum(int(e.find("BitLen").text) for e in device.findall(f"{tag}/Entry"))
            assert bits == (8 * pdo.size if pdo else 0)


def test_sii_image_carries_identity_sync_managers_and_pdos(layout):
    motion = layout.slaves[1]
    image = L.sii_image(motion)
    assert image[14] == L._sii_crc(image[:14])
    assert struct.unpack_from("<III", image, 0x10) == (motion.vendor_id, motion.product_code, motion.revision)
    categories, at = {}, 0x80
    while (kind := struct.unpack_from("<H", image, at)[0]) != L.CAT_END:
        words = struct.unpack_from("<H", image, at + 2)[0]
        categories[kind] = image[at + 4 : at + 4 + 2 * words]
        at += 4 + 2 * words
    sm = [struct.unpack_from("<HHBBBB", categories[L.CAT_SYNCM], 8 * k) for k in range(4)]
    assert sm[2] == (motion.outputs.sm_address, 38, L.SM_CONTROL_OUTPUTS, 0, 1, L.SM_TYPE_OUTPUTS)
    assert sm[3] == (motion.inputs.sm_address, 148, L.SM_CONTROL_INPUTS, 0, 1, L.SM_TYPE_INPUTS)
    for kind, pdo in ((L.CAT_TXPDO, motion.inputs), (L.CAT_RXPDO, motion.outputs)):
        data = categories[kind]
        n = data[2]
        assert sum(data[8 + 8 * k + 5] for k in range(n)) == 8 * pdo.size and data[3] == pdo.sm


@pytest.fixture()
def segment() -> S.Segment:
    return S.Segment(HexapodParams(), seed=1)


def configure(segment: S.Segment) -> None:
    """What a master writes before SAFE-OP: station addresses, the SMs and FMMUs from the SII."""
    for k in range(len(segment.escs)):
        one(segment, S.APWR, (-k) & 0xFFFF, S.REG_STATION, struct.pack("<H", 0x1001 + k))
    logical = 0
    for esc in segment.escs:
        f = 0
        for pdo, kind in ((esc.slave.outputs, 2), (esc.slave.inputs, 1)):
            if pdo is None:
                continue
            sm = struct.pack("<HHBBBB", pdo.sm_address, pdo.size, 0x20, 0, 1, 0)
            one(segment, S.FPWR, esc.station, S.REG_SM + 8 * pdo.sm, sm)
            fmmu = struct.pack("<IHBBHBBBxxx", logical, pdo.size, 0, 7, pdo.sm_address, 0, kind, 1)
            one(segment, S.FPWR, esc.station, S.REG_FMMU + 16 * f, fmmu)
            logical, f = logical + pdo.size, f + 1


def al(segment: S.Segment, station: int, state: int) -> tuple[int, int]:
    one(segment, S.FPWR, station, S.REG_AL_CONTROL, struct.pack("<H", state))
    _, data, _ = one(segment, S.FPRD, station, S.REG_AL_STATUS, bytes(6))
    status, _, code = struct.unpack("<HHH", data)
    return status, code


def test_addressing_and_working_counters(segment):
    adp, data, wkc = one(segment, S.BRD, 0, 0x0000, bytes(2))
    assert (adp, data[0], wkc) == (2, 0x11, 2)  # both slaves: ESC type ORed, ADP incremented twice
    assert one(segment, S.APWR, 0xFFFF, S.REG_STATION, b"\x02\x10")[2] == 1  # the second slave
    assert one(segment, S.APWR, 0x0000, S.REG_STATION, b"\x01\x10")[2] == 1
    assert one(segment, S.APRD, 0xFFFE, S.REG_STATION, bytes(2))[2] == 0  # no third slave
    assert one(segment, S.FPRD, 0x1002, S.REG_STATION, bytes(2))[1:] == (b"\x02\x10", 1)
    assert one(segment, S.FPRD, 0x1003, S.REG_STATION, bytes(2))[2] == 0
    assert one(segment, S.FPWR, 0x1001, 0x0000, b"\x99")[2] == 1  # read-only: counted, not written
    assert one(segment, S.FPRD, 0x1001, 0x0000, bytes(1))[1] == b"\x11"
    assert one(segment, S.BWR, 0, 0x0400, b"\x10\x00")[2] == 2
    assert one(segment, S.APRW, 0, 0x0400, b"\x20\x00")[1:] == (b"\x10\x00", 3)  # read old, write new
    assert one(segment, S.FPRD, 0x1001, 0x0400, bytes(2))[1] == b"\x20\x00"
    # ARMW: the addressed slave is read, the others write what it read (DC time distribution)
    assert one(segment, S.ARMW, 0, 0x0400, bytes(2))[1:] == (b"\x20\x00", 2)
    assert one(segment, S.FPRD, 0x1002, 0x0400, bytes(2))[1] == b"\x20\x00"
    # two datagrams in one frame, answered in order
    reply = answers(
        segment.process(frame((S.FPRD, 0x1001, 0x10, bytes(2)), (S.FPRD, 0x1002, 0x10, bytes(2))))
    )
    assert [(d, w) for _, d, w in reply] == [(b"\x01\x10", 1), (b"\x02\x10", 1)]
    # SII through the EEPROM interface: command read of word 0x0008 (vendor ID)
    one(segment, S.FPWR, 0x1002, S.REG_EEPROM_CONTROL, struct.pack("<HI", 0x0100, 0x000A))
    data = one(segment, S.FPRD, 0x1002, S.REG_EEPROM_DATA, bytes(4))[1]
    assert struct.unpack("<I", data)[0] == segment.layout.slaves[1].product_code


def test_al_state_machine_refuses_invalid_transitions_and_configurations(segment):
    configure(segment)
    assert al(segment, 0x1002, S.OP) == (S.INIT | S.ERROR_FLAG, S.AL_INVALID_CHANGE)  # INIT -> OP
    assert al(segment, 0x1002, S.PREOP) == (S.INIT | S.ERROR_FLAG, S.AL_INVALID_CHANGE)  # not acknowledged
    assert al(segment, 0x1002, S.PREOP | S.ERROR_FLAG) == (S.PREOP, 0)  # acknowledged
    one(segment, S.FPWR, 0x1002, S.REG_SM + 8 * 3 + 2, b"\x10")  # the input SM 16 bytes long
    assert al(segment, 0x1002, S.SAFEOP) == (S.PREOP | S.ERROR_FLAG, S.AL_INVALID_INPUTS)
    one(segment, S.FPWR, 0x1002, S.REG_SM + 8 * 3 + 2, struct.pack("<H", 148))
    one(segment, S.FPWR, 0x1002, S.REG_SM + 8 * 2 + 6, b"\x00")  # the output SM deactivated
    assert al(segment, 0x1002, S.SAFEOP | S.ERROR_FLAG) == (S.PREOP | S.ERROR_FLAG, S.AL_INVALID_OUTPUTS)
    one(segment, S.FPWR, 0x1002, S.REG_SM + 8 * 2 + 6, b"\x01")
    assert al(segment, 0x1002, S.SAFEOP | S.ERROR_FLAG) == (S.SAFEOP, 0)
    assert al(segment, 0x1002, 0x07) == (S.SAFEOP | S.ERROR_FLAG, S.AL_UNKNOWN_STATE)
    assert al(segment, 0x1002, S.INIT) == (S.INIT, 0)


def test_process_data_counts_by_state_and_steps_the_robot_on_a_new_toggle(segment):
    configure(segment)
    for station in (0x1001, 0x1002):
        for state in (S.PREOP, S.SAFEOP):
            al(segment, station, state)
    # the logical image of `configure`: IMU inputs (20 bytes), motion outputs (38), motion inputs (148)
    out = np.zeros((), segment.layout.slaves[1].outputs.dtype)
    out["current"] = 500  # 0.5 A
    data = bytes(20) + out.tobytes() + bytes(148)
    assert one(segment, S.LRW, 0, 0, data)[2] == 2  # SAFE-OP: inputs only (1 + 1)
    assert one(segment, S.LRD, 0, 0, bytes(206))[2] == 2
    al(segment, 0x1001, S.OP)
    al(segment, 0x1002, S.OP)
    assert one(segment, S.LWR, 0, 0, data)[2] == 1
    assert one(segment, S.LRW, 0, 0, data)[2] == 4  # motion read 1 + write 2, IMU read 1
    assert segment.sample == 0  # first toggle seen: the reference, nothing stepped
    out["control"] = 0x8001  # enable, toggle flipped
    _, reply, wkc = one(segment, S.LRW, 0, 0, bytes(20) + out.tobytes() + bytes(148))
    assert wkc == 4 and segment.sample == 1 and segment.sim.enabled
    motion = np.frombuffer(reply[58:], segment.layout.slaves[1].inputs.dtype)[0]
    assert int(motion["sample"]) == 1 and int(motion["status"]) & 0x0002  # drives enabled
    assert np.array_equal(motion["joint_counts"], segment.sensors.joint_counts)
    one(segment, S.LRW, 0, 0, bytes(20) + out.tobytes() + bytes(148))
    assert segment.sample == 1  # the same toggle again: no step


def test_injected_wrong_working_counter(layout):
    segment = S.Segment(HexapodParams(), fault="wrong-wkc", fault_at=0)
    configure(segment)
    for station in (0x1001, 0x1002):
        for state in (S.PREOP, S.SAFEOP, S.OP):
            al(segment, station, state)
    assert one(segment, S.LRW, 0, 0, bytes(206))[2] == 3
    with pytest.raises(ValueError, match="ecat-sim fault 'x'; allowed: none, lost-frames"):
        S.Segment(HexapodParams(), fault="x")


def test_bad_interfaces_are_refused_in_one_line(hexapod, thesis_bundle):
    sim = hexapod("ecat-sim", "--ifname", "hx-no-such0", "--idle-timeout", "1")
    assert sim.returncode == 2 and len(sim.stderr.strip().splitlines()) == 1, sim.stderr
    assert sim.stderr.startswith("hexapod ecat-sim: --ifname hx-no-such0: cannot answer raw frames there")
    run = hexapod(
        "run", "--bundle", str(thesis_bundle.path), "--hardware", "ethercat", "--ifname", "hx-no-such0"
    )
    assert run.returncode == 2 and len(run.stderr.strip().splitlines()) == 1, run.stderr
    assert run.stderr.startswith("hexapod run: ethercat: cannot open hx-no-such0 for raw frames")
    bad = hexapod("ecat-sim", "--ifname", "x", "--fault-at", "-1")
    assert bad.returncode == 2 and "--fault-at: -1: allowed range 0 to" in bad.stderr
