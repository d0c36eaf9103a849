"""The fixture page's API (web/api/fixtures.py) over a real store: the model versions and the checks, and the
page itself served to a logged-in user."""

from __future__ import annotations

from tests.web.conftest import session

MODEL = {"level_x_deg": 0.0, "level_y_deg": 0.05, "outer_offset_deg": 0.02, "inner_offset_deg": -0.01,
         "nonorth_deg": 0.01, "mounts_deg": {"0": [0.1, -0.2, 0.3]},
         "parameters": {"level_y": {"value": 0.05, "sigma": 0.0015}}, "unobservable": {"level_x": "why"}}


def test_a_fixtures_models_and_checks(dashboard, web_store):
    base, _ = dashboard
    v1 = web_store.add_fixture_model("bay-7", MODEL, "tess", "var/fixture/a.json", "0" * 64)
    for k, ok in enumerate((True, True, False)):
        web_store.add_fixture_check("bay-7", v1, ok, {"rms_deg": 0.01 + 0.02 * k, "max_deg": 0.03,
                                                      "criterion": {"on": "rms_deg", "limit_deg": 0.02}}, "tess")
    with session(base, "quinn") as c:
        f = c.get("/api/v1/fixtures/bay-7").json()
        assert [m["version"] for m in f["models"]] == [1] and f["models"][0]["model"]["parameters"]
        assert [ch["passed"] for ch in f["checks"]] == [False, True, True]  # newest first
        assert f["checks"][0]["residuals"]["rms_deg"] == 0.05 and isinstance(f["checks"][0]["at"], str)
        assert len(c.get("/api/v1/fixtures/bay-7?checks=1").json()["checks"]) == 1
        missing = c.get("/api/v1/fixtures/bay-9")
        assert missing.status_code == 404 and "bay-9" in missing.json()["detail"]
        page = c.get("/fixtures/bay-7")
        assert page.status_code == 200 and "/static/fixture.js" in page.text
