"""``evaluate geometries=<file.json>``: explicit geometries instead of a test case, bad entries refused."""

from __future__ import annotations

import json

import pytest

from velcro_rl.envs import Geometry
from velcro_rl.envs.geometry import geometries_from_json, geometry_to_dict
from velcro_rl.evaluation.runner import run

GEOMETRIES = [{"kind": "cylinder", "offset": [0.1, 0.0, 0.0], "euler": [0.2, -0.3, 1.0], "radius": 0.8},
              {"kind": "flat", "euler": [0.0, 0.0, 0.5]}]


def test_a_geometry_file_is_read_field_by_field(tmp_path):
    path = tmp_path / "mine.json"
    path.write_text(json.dumps(GEOMETRIES))
    got = geometries_from_json(path)
    assert got == [Geometry("cylinder", (0.1, 0.0, 0.0), (0.2, -0.3, 1.0), 0.8), Geometry("flat", euler=(0.0, 0.0, 0.5))]


@pytest.mark.parametrize("entries, message", [
    ([GEOMETRIES[0], {"kind": "flat", "radiuss": 1.0}], r"entry 1 has unknown field\(s\) \['radiuss'\]"),
    ([{"kind": "cylinder", "radius": 0.05}], r"entry 0: Geometry.radius must be in \[0.2, 100\] m"),
    ([GEOMETRIES[1], {"kind": "sphere"}], r"entry 1: Geometry.kind must be one of"),
    ([GEOMETRIES[1], "flat"], r"entry 1 must be an object"),
    ({"kind": "flat"}, r"expected a non-empty JSON list"),
])
def test_a_bad_entry_is_refused_by_index_and_field(tmp_path, entries, message):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(entries))
    with pytest.raises(ValueError, match=message):
        geometries_from_json(path)


def test_evaluate_runs_the_file_geometries_on_the_real_simulator(tmp_path):
    path = tmp_path / "mine.json"
    path.write_text(json.dumps(GEOMETRIES))
    report = run({"agent": {"name": "geom_greedy"}, "geometries": str(path), "progress": False}, output_dir=str(tmp_path))
    assert report["case"] is None and report["geometries"] == str(path)
    assert [e["geometry"] for e in report["episodes"]] == [geometry_to_dict(g) for g in geometries_from_json(path)]
    assert report["output"] == str(tmp_path / "eval_geom_greedy_mine.json")
    assert report["summary"]["eta"] == 1.0  # GeomGreedy peels both (it peels every test geometry)
