"""Control-plane messages as JSON documents: bit for bit back, and a schema that says so."""

import base64
import json

import numpy as np
import pytest
from pydantic import ValidationError

from coopsense.protocol.codec import encode
from coopsense.protocol.jsonform import array_doc, array_of, from_doc, schema_of, to_doc
from coopsense.protocol.messages import ALL_MESSAGES, MapReply, Message, WorldState, f64, i32
from tests.protocol.test_codec import MAKERS, Draw


@pytest.mark.parametrize("cls", MAKERS, ids=lambda c: c.__name__)
@pytest.mark.parametrize("seed", range(20))
def test_a_document_through_json_text_gives_the_message_back_to_the_bit(
    cls: type[Message], seed: int
) -> None:
    msg = MAKERS[cls](Draw(seed))  # subnormals, -0.0, the extremes among the floats
    text = json.dumps(to_doc(msg), allow_nan=False)
    back = from_doc(json.loads(text), cls)
    assert encode(back) == encode(msg)  # the codec's bytes: every field, every array's bits


def test_an_array_is_its_dtype_shape_and_raw_bytes_in_base64() -> None:
    values = np.array([[1.5, -0.0], [5e-324, 2.0]])
    doc = array_doc(values, "<f8")
    assert doc["dtype"] == "<f8"
    assert doc["shape"] == [2, 2]
    assert base64.b64decode(doc["data"]) == values.astype("<f8").tobytes()  # C order, LE
    assert array_of(doc).tobytes() == values.tobytes()


def test_an_array_whose_bytes_do_not_fill_its_shape_is_refused() -> None:
    doc = array_doc(np.zeros(3), "<f8") | {"shape": [4]}
    with pytest.raises(ValueError, match="has 24 bytes"):
        array_of(doc)


def test_a_document_that_breaks_the_message_rules_is_refused() -> None:
    doc = to_doc(WorldState(tick=1, ids=i32([0, 1]), q=f64(np.zeros((2, 2)))))
    doc["q"] = array_doc(np.array([[np.nan, 0.0], [0.0, 0.0]]), "<f8")
    with pytest.raises(ValidationError, match="NaN"):
        from_doc(doc, WorldState)


@pytest.mark.parametrize("cls", ALL_MESSAGES, ids=lambda c: c.__name__)
def test_the_schema_names_every_field_and_types_every_array(cls: type[Message]) -> None:
    schema = schema_of(cls)
    assert schema["title"] == f"coopsense.{cls.__name__}"
    assert set(schema["properties"]) == set(cls.model_fields) == set(schema["required"])
    for name in cls.ARRAYS:
        assert schema["properties"][name] == {"$ref": "#/$defs/NDArray"}
    assert schema["$defs"]["NDArray"]["required"] == ["dtype", "shape", "data"]
    json.dumps(schema)  # plain JSON


def test_a_document_has_exactly_the_schema_s_properties() -> None:
    msg = MAKERS[MapReply](Draw(0))
    assert set(to_doc(msg)) == set(schema_of(MapReply)["properties"])
