"""The EtherCAT process-data layout of the robot's two slaves, read from one data file.

``ethercat_layout.json`` (next to this module) is the one description of the bus: each slave's
identity (vendor ID, product code, revision), its sync-manager addresses, and its input and
output PDO with every entry's type (bit width), count, unit and scale, little-endian, byte-aligned.
The file says why it is laid out as it is (the thesis names the two FB1111-0142 boards, not their
process data). From it:

* `Layout`: NumPy dtypes of each slave's input and output process data (`Pdo.dtype`), the
  physical value of an entry is ``raw * scale`` in its unit;
* `layout_sha256`: the hash of its canonical JSON, which a bundle's ``interface.json`` records
  (`interface_record`) and the runtime checks against the file it runs with;
* `esi_xml`: the ESI (EtherCAT Slave Information, ETG.2000) XML of each slave, for the firmware
  author and a master's configuration tool (``hexapod ecat-sim --write-esi DIR`` writes them;
  docs/ethercat/ holds the generated files, a test keeps them equal);
* `sii_image`: the slave's SII EEPROM contents (ETG.1000.6 / ETG.2010 word layout: identity at
  word 0x0008, mailbox words zero, the categories STRINGS 10, GENERAL 30, FMMU 40, SYNCM 41,
  TXPDO 50, RXPDO 51 from word 0x0040), which the simulated segment (`ethercat_sim`) serves and
  from which a SOEM master maps the process data.
"""

from __future__ import annotations

import hashlib
import json
import pathlib
import struct
from dataclasses import dataclass
from typing import Any
from xml.sax.saxutils import escape

import numpy as np

LAYOUT_FILE = pathlib.Path(__file__).with_name("ethercat_layout.json")

# ESI / CoE data types (ETG.1000.6 Table "basic data types"): name, NumPy type, bits, CoE index
TYPES = {
    "INT16": ("<i2", 16, 0x0003),
    "UINT16": ("<u2", 16, 0x0006),
    "INT32": ("<i4", 32, 0x0004),
    "UINT32": ("<u4", 32, 0x0007),
}
ESI_TYPE = {"INT16": "INT", "UINT16": "UINT", "INT32": "DINT", "UINT32": "UDINT"}

# Sync-manager control bytes (ETG.1000.4 register 0x0804): buffered mode; direction write
# (ECAT writes: outputs) with the SM watchdog enabled, or read (ECAT reads: inputs) with the
# ECAT event enabled.
SM_CONTROL_OUTPUTS = 0x64
SM_CONTROL_INPUTS = 0x20
SM_TYPE_OUTPUTS, SM_TYPE_INPUTS = 3, 4  # SII SYNCM category: process data out / in
FMMU_OUTPUTS, FMMU_INPUTS = 1, 2  # SII FMMU category
CAT_STRINGS, CAT_GENERAL, CAT_FMMU, CAT_SYNCM, CAT_TXPDO, CAT_RXPDO, CAT_END = 10, 30, 40, 41, 50, 51, 0xFFFF


@dataclass(frozen=True)
class Entry:
    """One PDO entry: `count` values of `type`, physical value = raw * `scale` [`unit`]."""

    name: str
    type: str
    count: int
    unit: str
    scale: float
    index: int
    bits: dict[str, int]

    @property
    def bit_length(self) -> int:
        return TYPES[self.type][1]


@dataclass(frozen=True)
class Pdo:
    """A slave's process data in one direction, mapped to one sync manager."""

    index: int
    sm: int
    sm_address: int
    entries: tuple[Entry, ...]

    @property
    def dtype(self) -> np.dtype:
        """The packed little-endian structured dtype of the process data."""
        return np.dtype(
            [
                (e.name, TYPES[e.type][0], (e.count,)) if e.count > 1 else (e.name, TYPES[e.type][0])
                for e in self.entries
            ]
        )

    @property
    def size(self) -> int:
        return self.dtype.itemsize

    def entry(self, name: str) -> Entry:
        return next(e for e in self.entries if e.name == name)


@dataclass(frozen=True)
class Slave:
    """One slave of the segment, by its position on the bus (1-based, as SOEM counts)."""

    position: int
    name: str
    role: str
    vendor_id: int
    product_code: int
    revision: int
    inputs: Pdo | None
    outputs: Pdo | None


@dataclass(frozen=True)
class Layout:
    name: str
    version: int
    slaves: tuple[Slave, ...]
    sha256: str
    document: dict[str, Any]


def _pdo(doc: Any, where: str) -> Pdo | None:
    if doc is None:
        return None
    entries = []
    for e in doc["entries"]:
        if e["type"] not in TYPES:
            raise ValueError(f"{where}: entry {e['name']!r} type {e['type']!r}; allowed: {', '.join(TYPES)}")
        entries.append(
            Entry(
                e["name"],
                e["type"],
                int(e["count"]),
                e["unit"],
                float(e["scale"]),
                int(e["index"]),
                e.get("bits", {}),
            )
        )
    return Pdo(int(doc["pdo"]), int(doc["sm"]), int(doc["sm_address"]), tuple(entries))


def layout_sha256(document: dict[str, Any]) -> str:
    """The sha256 of a layout document's canonical JSON (sorted keys, no whitespace)."""
    text = json.dumps(document, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def load_layout(path: str | pathlib.Path = LAYOUT_FILE) -> Layout:
    """Reads a layout file (default: the shipped ``ethercat_layout.json``).

    Raises:
      ValueError: naming the field that is wrong.
    """
    document = json.loads(pathlib.Path(path).read_text(encoding="utf-8"))
    if document.get("byte_order") != "little-endian":
        raise ValueError(f"{path}: byte_order {document.get('byte_order')!r}; allowed: 'little-endian'")
    slaves = []
    for i, s in enumerate(document["slaves"]):
        where = f"{path}: slave {i + 1}"
        if s["position"] != i + 1:
            raise ValueError(f"{where}: position {s['position']}; allowed: {i + 1} (in bus order)")
        slaves.append(
            Slave(
                int(s["position"]),
                s["name"],
                s["role"],
                int(s["vendor_id"]),
                int(s["product_code"]),
                int(s["revision"]),
                _pdo(s["inputs"], where),
                _pdo(s["outputs"], where),
            )
        )
    return Layout(
        document["name"], int(document["version"]), tuple(slaves), layout_sha256(document), document
    )


def interface_record(layout: Layout) -> dict[str, Any]:
    """What a bundle's ``interface.json`` records of the bus: the layout's name, version, hash and
    each slave's identity and process-data sizes (bytes)."""
    return {
        "name": layout.name,
        "version": layout.version,
        "sha256": layout.sha256,
        "slaves": [
            {
                "position": s.position,
                "name": s.name,
                "vendor_id": s.vendor_id,
                "product_code": s.product_code,
                "revision": s.revision,
                "input_bytes": s.inputs.size if s.inputs else 0,
                "output_bytes": s.outputs.size if s.outputs else 0,
            }
            for s in layout.slaves
        ],
    }


def _entry_names(e: Entry) -> list[str]:
    return [e.name] if e.count == 1 else [f"{e.name} {k}" for k in range(e.count)]


def _hex(value: int, digits: int = 8) -> str:
    return f"#x{value:0{digits}x}"


def esi_xml(layout: Layout, slave: Slave) -> str:
    """The ESI XML (ETG.2000 EtherCATInfo) of one slave, generated from the layout."""
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f"<!-- Generated from {LAYOUT_FILE.name} ({layout.name} v{layout.version}, sha256 {layout.sha256}); "
        "do not edit: regenerate it with the write-esi option of hexapod ecat-sim. Units and scales of the "
        "entries are in the entry names: physical value = raw * scale. -->",
        '<EtherCATInfo Version="1.6">',
        f"  <Vendor><Id>{_hex(slave.vendor_id)}</Id><Name>Beckhoff Automation GmbH</Name></Vendor>",
        "  <Descriptions>",
        "    <Groups><Group><Type>Hexapod</Type><Name>Hexapod robot I/O</Name></Group></Groups>",
        "    <Devices>",
        '      <Device Physics="YY">',
        f'        <Type ProductCode="{_hex(slave.product_code)}" RevisionNo="{_hex(slave.revision)}">'
        f"{escape(slave.name)}</Type>",
        f"        <Name>{escape(slave.name)}: {escape(slave.role)}</Name>",
        "        <GroupType>Hexapod</GroupType>",
    ]
    if slave.outputs:
        lines.append("        <Fmmu>Outputs</Fmmu>")
    if slave.inputs:
        lines.append("        <Fmmu>Inputs</Fmmu>")
    for pdo, kind, control in (
        (slave.outputs, "Outputs", SM_CONTROL_OUTPUTS),
        (slave.inputs, "Inputs", SM_CONTROL_INPUTS),
    ):
        if pdo:
            lines.append(
                f'        <Sm StartAddress="{_hex(pdo.sm_address, 4)}" ControlByte="{_hex(control, 2)}" '
                f'DefaultSize="{pdo.size}" Enable="1">{kind}</Sm>'
            )
    for pdo, tag, kind in ((slave.outputs, "RxPdo", "Outputs"), (slave.inputs, "TxPdo", "Inputs")):
        if not pdo:
            continue
        lines.append(f'        <{tag} Fixed="1" Mandatory="1" Sm="{pdo.sm}">')
        lines.append(f"          <Index>{_hex(pdo.index, 4)}</Index><Name>{kind}</Name>")
        for e in pdo.entries:
            for k, name in enumerate(_entry_names(e)):
                unit = f"{e.scale:g} {e.unit}"
                lines.append(
                    f"          <Entry><Index>{_hex(e.index, 4)}</Index><SubIndex>{k + 1}</SubIndex>"
                    f"<BitLen>{e.bit_length}</BitLen><Name>{escape(name)} [{escape(unit)}]</Name>"
                    f"<DataType>{ESI_TYPE[e.type]}</DataType></Entry>"
                )
        lines.append(f"        </{tag}>")
    lines += [
        "        <Eeprom>",
        f"          <ByteSize>{len(sii_image(slave))}</ByteSize>",
        f"          <ConfigData>{sii_image(slave)[:14].hex().upper()}</ConfigData>",
        "        </Eeprom>",
        "      </Device>",
        "    </Devices>",
        "  </Descriptions>",
        "</EtherCATInfo>",
        "",
    ]
    return "\n".join(lines)


def _category(kind: int, data: bytes) -> bytes:
    if len(data) % 2:
        data += b"\0"
    return struct.pack("<HH", kind, len(data) // 2) + data


def _sii_crc(data: bytes) -> int:
    """CRC-8 (polynomial x^8 + x^2 + x + 1, initial 0xFF) of SII words 0-6 (ETG.2010)."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def sii_image(slave: Slave, product_code: int | None = None) -> bytes:
    """The SII EEPROM contents of a slave (`product_code` overrides the layout's, for the
    wrong-slave fault of the simulated segment)."""
    product = slave.product_code if product_code is None else product_code
    strings = [slave.name.encode(), b"Hexapod", b"Outputs", b"Inputs"]
    config = struct.pack("<HHHHH", 0x0005, 0, 0, 0, 0) + b"\0" * 4  # PDI: SPI slave (FB1111-0142)
    words = bytearray(config)
    words += struct.pack("<H", _sii_crc(bytes(words)))
    words += struct.pack("<IIII", slave.vendor_id, product, slave.revision, 0)
    words += b"\0" * (0x003E * 2 - len(words))  # bootstrap and mailbox words: no mailbox
    words += struct.pack("<HH", 1, 1)  # 0x003E size (KiBit - 1), 0x003F version
    string_data = bytes([len(strings)]) + b"".join(bytes([len(s)]) + s for s in strings)
    general = bytearray(32)
    general[0], general[1], general[2], general[3] = 2, 0, 0, 1  # group, image, order, name (string indices)
    words += _category(CAT_STRINGS, string_data)
    words += _category(CAT_GENERAL, bytes(general))
    fmmus = bytes([FMMU_OUTPUTS] * bool(slave.outputs) + [FMMU_INPUTS] * bool(slave.inputs))
    words += _category(CAT_FMMU, fmmus)
    syncm = bytearray(8 * 4)  # SM0 and SM1 (mailbox) unused
    for pdo, control, kind in (
        (slave.outputs, SM_CONTROL_OUTPUTS, SM_TYPE_OUTPUTS),
        (slave.inputs, SM_CONTROL_INPUTS, SM_TYPE_INPUTS),
    ):
        if pdo:
            syncm[8 * pdo.sm : 8 * pdo.sm + 8] = struct.pack(
                "<HHBBBB", pdo.sm_address, pdo.size, control, 0, 1, kind
            )
    words += _category(CAT_SYNCM, bytes(syncm))
    for pdo, kind, name in ((slave.inputs, CAT_TXPDO, 4), (slave.outputs, CAT_RXPDO, 3)):
        if not pdo:
            continue
        n = sum(e.count for e in pdo.entries)
        data = struct.pack("<HBBBBH", pdo.index, n, pdo.sm, 0, name, 0)
        for e in pdo.entries:
            for k in range(e.count):
                data += struct.pack("<HBBBBH", e.index, k + 1, 0, TYPES[e.type][2], e.bit_length, 0)
        words += _category(kind, data)
    words += struct.pack("<H", CAT_END)
    words += b"\xff" * (-len(words) % 128)
    return bytes(words)
