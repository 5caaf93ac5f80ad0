"""JSON output that other programs can parse, and configs whose infinities survive."""

import json
import math

import numpy as np

from drmpc.core.files import atomic_write_json, dumps_json


def test_printed_json_has_no_nan_or_infinity_tokens():
    text = dumps_json({"a": float("nan"), "b": [math.inf, 1.5], "c": np.float32(-np.inf), "d": 2})
    assert text == '{"a": null, "b": [null, 1.5], "c": null, "d": 2}'
    # A strict parser accepts it.
    json.loads(text, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))


def test_files_keep_infinities_that_configs_need(tmp_path):
    atomic_write_json(tmp_path / "c.json", {"disturbance_radius": math.inf})
    assert json.loads((tmp_path / "c.json").read_text()) == {"disturbance_radius": math.inf}
