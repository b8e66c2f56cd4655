"""docs/protocol.md against pneuservo.rt.protocol: the worked examples' bytes, the struct strings and the flags."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

from pneuservo.rt import protocol as pr
from pneuservo.rt.io import StatusFlag
from pneuservo.sim.scenario import scenario_from_dict

pytestmark = pytest.mark.untimed  # no wall-clock waits: the first pass (tests/conftest.py)

DOC = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"
_HEX_LINE = re.compile(r"^[0-9a-f]{2}( {1,2}[0-9a-f]{2})*$")
MEAS_FLOATS = ("x", "p1", "p2", "true_x", "true_v", "true_p1", "true_p2", "true_z1", "true_z2", "true_f_ext",
               "true_p_supply", "prev_u1", "prev_u2", "prev_f_ext", "prev_p_supply")


def examples() -> list[tuple[str, dict[str, str], bytes, str]]:
    """Every worked example of the doc: (packet kind, field values, the hex's bytes, a JSON body line or "")."""
    found = []
    for block in re.findall(r"```text\n(# .*?)```", DOC.read_text(), flags=re.S):
        lines = block.strip().splitlines()
        comments = [line[2:] for line in lines if line.startswith("# ")]
        kind = comments[0].split()[0]
        fields = dict(tok.split("=", 1) for c in comments for tok in c.split() if "=" in tok)
        data = bytes.fromhex(" ".join(line for line in lines if _HEX_LINE.match(line)))
        body = next((line for line in lines if line.startswith("{")), "")
        found.append((kind, fields, data, body))
    return found


def test_the_doc_has_an_example_of_every_packet():
    assert {kind for kind, *_ in examples()} == {"cmd", "meas", "reset", "ack", "bye"}


@pytest.mark.parametrize("kind, fields, data, body", examples(), ids=lambda v: v if isinstance(v, str) else None)
def test_every_example_decodes_and_is_what_the_packer_makes(kind, fields, data, body):
    code = {"cmd": pr.CMD, "meas": pr.MEAS, "reset": pr.RESET, "ack": pr.ACK, "bye": pr.BYE}[kind]
    whole = data + body.encode()
    assert pr.packet_type(whole, len(whole)) == code
    if kind == "cmd":
        values = (int(fields["seq"]), int(fields["flags"]), int(fields["t_send_ns"]), float(fields["u1"]),
                  float(fields["u2"]))
        assert data == pr.CMD_STRUCT.pack(pr.MAGIC, pr.VERSION, pr.CMD, *values)
        assert pr.CMD_STRUCT.unpack(data)[3:] == values
    elif kind == "meas":
        ints = (int(fields["seq"]), int(fields["flags"]), int(fields["t_echo_ns"]), int(fields["t_plant_ns"]))
        floats = tuple(float(fields[name]) for name in MEAS_FLOATS)
        assert data == pr.MEAS_STRUCT.pack(pr.MAGIC, pr.VERSION, pr.MEAS, *ints, *floats)
        decoded = pr.MEAS_STRUCT.unpack(data)
        assert decoded[3:7] == ints
        assert all(a == b or (math.isnan(a) and math.isnan(b)) for a, b in zip(decoded[7:], floats, strict=True))
    else:
        got_kind, header_field, decoded = pr.unpack_control(whole, len(whole))
        assert got_kind == code
        assert header_field == int(fields["nonce" if kind != "bye" else "session"])
        assert whole == pr.pack_control(code, header_field, decoded)
        if kind == "reset":
            assert set(decoded) == {"nonce", "scenario", "learning", "rig_scenario", "faults"}
            assert decoded["nonce"] == header_field
            assert scenario_from_dict(decoded["scenario"]).name == "position_adaptive"
        elif kind == "ack":
            assert isinstance(decoded["ok"], bool)
            assert {"session", "mode", "period"} <= set(decoded) if decoded["ok"] else "error" in decoded
        else:
            assert decoded == {}
        assert json.loads(body or "{}") == (decoded if body else {})


def test_the_struct_strings_and_flags_in_the_doc_are_the_code_s():
    text = DOC.read_text()
    for struct, size in ((pr.CMD_STRUCT, 40), (pr.MEAS_STRUCT, 152), (pr.CONTROL_HEADER, 12)):
        assert struct.size == size and f"`{struct.format}`" in text
    rows = dict(re.findall(r"^\| \d \| (\d+) \| `(\w+)` \|", text, flags=re.M))
    assert {int(v): name for v, name in rows.items()} == {
        StatusFlag.PLANT_WATCHDOG: "watchdog", StatusFlag.PLANT_FAULT: "fault", StatusFlag.PLANT_END: "end",
        StatusFlag.RETRANSMITTED: "retransmitted", StatusFlag.PLANT_STOPPED: "stopped"}
    assert f"bit 0 ({pr.CMD_SAFE}) **SAFE**" in text and f"bit 1 ({pr.CMD_STOP}) **STOP**" in text
    assert f"`{pr.MAGIC:#010X}`".replace("0X", "0x") in text
