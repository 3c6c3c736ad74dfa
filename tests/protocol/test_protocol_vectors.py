"""Golden vectors: the committed files are what the generator produces, decode to the documented content, and
re-encode byte for byte; every invalid vector is refused with its documented error code."""
import hashlib
import json
import subprocess
import sys

import pytest

from actseg.protocol import ProtocolError, decode, encode
from actseg.protocol.describe import describe
from tests.helpers import VECTORS

INDEX = json.loads((VECTORS / "index.json").read_text())


@pytest.mark.parametrize("entry", INDEX["valid"], ids=lambda e: e["file"])
def test_valid_vector_roundtrips_byte_for_byte(entry):
    data = (VECTORS / entry["file"]).read_bytes()
    assert len(data) == entry["bytes"]
    assert hashlib.sha256(data).hexdigest() == entry["sha256"]
    msg = decode(data)
    assert msg.TYPE == entry["type"]
    assert describe(msg) == entry["decoded"]
    assert encode(msg) == data


@pytest.mark.parametrize("entry", INDEX["invalid"], ids=lambda e: e["file"])
def test_invalid_vector_is_refused_with_its_code(entry):
    data = (VECTORS / entry["file"]).read_bytes()
    with pytest.raises(ProtocolError) as info:
        decode(data)
    assert int(info.value.code) == entry["error_code"], str(info.value)


def test_committed_vectors_equal_generator_output(tmp_path):
    subprocess.run([sys.executable, str(VECTORS / "make_vectors.py"), str(tmp_path)], check=True,
                   capture_output=True)
    generated = sorted(p.name for p in tmp_path.iterdir())
    committed = sorted(p.name for p in VECTORS.iterdir() if p.suffix in (".msgpack", ".json"))
    assert generated == committed
    for name in generated:
        assert (tmp_path / name).read_bytes() == (VECTORS / name).read_bytes(), name


def test_every_message_type_has_a_vector():
    from actseg.protocol import ALL
    assert {e["type"] for e in INDEX["valid"]} == set(ALL)


def test_spec_documents_every_message_field_and_error_code():
    from actseg.protocol import ALL, ErrorCode
    from actseg.protocol.messages import EVENT_RECORD, STREAM_SUMMARY
    spec = (VECTORS.parent / "SPEC.md").read_text()
    for type_name, cls in ALL.items():
        assert f"`{type_name}`" in spec, type_name
        for f in cls.FIELDS:
            assert f"`{f.name}`" in spec or f" {f.name}," in spec or f"{f.name}}}" in spec, (type_name, f.name)
    for f in EVENT_RECORD.fields + STREAM_SUMMARY.fields:
        assert f.name in spec
    for code in ErrorCode:
        assert f"| {int(code)} | `{code.name}` |" in spec, code
