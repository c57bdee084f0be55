"""Unit tests of the paper's metrics on handmade episode records."""

import json

import pytest

from velcro_rl.evaluation.metrics import EpisodeResult, flat_metrics, peeled_histogram, summarize


def _ep(i, success, t, ret, peeled, lost=False):
    return EpisodeResult(index=i, geometry={"kind": "flat"}, success=success, lost_hold=lost,
                         finish_time=t, episode_return=ret, peeled=peeled, decisions=t)


def test_histogram_bins_edges():
    # 0.2 belongs to the second bin, 1.0 to the last, values outside [0, 1] are clipped.
    h = peeled_histogram([0.0, 0.19999, 0.2, 0.4, 0.6, 0.79, 0.8, 1.0, 1.2, -0.1])
    assert h == pytest.approx([0.3, 0.1, 0.1, 0.2, 0.3])
    assert sum(h) == pytest.approx(1.0)
    assert peeled_histogram([]) == [0.0] * 5


def test_summary_values():
    eps = [
        _ep(0, True, 40, 216, 1.0),
        _ep(1, True, 60, 216, 1.0),
        _ep(2, False, 12, 30, 30 / 216, lost=True),
        _ep(3, False, 200, 108, 0.5),
    ]
    s = summarize(eps, time_limit=200)
    assert s["episodes"] == 4
    assert s["eta"] == 0.5
    assert s["t_f"] == 50.0  # over successes only
    assert s["t_f_capped"] == (40 + 60 + 200 + 200) / 4
    assert s["G"] == pytest.approx((216 + 216 + 30 + 108) / 4)
    assert s["lost_hold_rate"] == 0.25
    assert s["peeled_hist"] == {"0-20": 0.25, "20-40": 0.0, "40-60": 0.25, "60-80": 0.0, "80-100": 0.5}
    json.dumps(s)  # JSON-ready
    flat = flat_metrics(s)
    assert flat["eval/eta"] == 0.5 and flat["eval/peeled_80_100"] == 0.5
    assert "eval/peeled_hist" not in flat


def test_summary_without_successes_and_empty():
    s = summarize([_ep(0, False, 200, 3, 0.01)])
    assert s["eta"] == 0.0 and s["t_f"] is None
    assert "eval/t_f" not in flat_metrics(s)
    empty = summarize([])
    assert empty["episodes"] == 0 and empty["eta"] is None


def test_record_roundtrip():
    e = _ep(3, True, 10, 216, 1.0)
    assert EpisodeResult.from_dict({**e.to_dict(), "extra": 1}) == e


def test_action_share():
    a, b = _ep(0, True, 4, 216, 1.0), _ep(1, False, 2, 0, 0.0)
    a.action_counts, b.action_counts = [0, 0, 0, 0, 4, 0], [2, 0, 0, 0, 0, 0]
    s = summarize([a, b])
    assert s["action_share"] == pytest.approx([1 / 3, 0, 0, 0, 2 / 3, 0])
    assert flat_metrics(s)["eval/action_share_4"] == pytest.approx(2 / 3)
    assert summarize([_ep(0, True, 1, 1, 1.0)])["action_share"] is None
