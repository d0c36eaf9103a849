"""Which fixture model a run calibrates with, and where it came from: the records store's latest version for the
bay's fixture id, a model file (`station run --fixture-model FILE`), the simulated bay's truth, or none (an
ideal model, said so in each unit's notes). The model is station.calib.fixture.FixtureModel's dict."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from station.calib.fixture import FixtureModel
from station.calib.ringdown import RingDown


@dataclass(frozen=True)
class FixtureUse:
    model: dict = field(default_factory=dict)  # FixtureModel.as_dict() (+ sigma, if characterised)
    version: int | None = None  # the stored version (records store), None for a file, the sim or no model
    source: str = "none"

    @property
    def ideal(self) -> bool:
        return self.source == "none"

    def fixture_model(self) -> FixtureModel:
        return FixtureModel.from_dict(self.model)

    @property
    def note(self) -> str:
        if self.ideal:
            return "no fixture model: calibrated in the case frame of an ideal fixture (not characterised)"
        v = f" v{self.version}" if self.version is not None else ""
        return f"fixture model{v} from {self.source}"


def from_file(path: str | Path) -> FixtureUse:
    """A model file: JSON with FixtureModel's keys (what `station fixture show --json` prints under "model",
    or that document itself)."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"fixture model {p}: {exc}") from None
    if isinstance(data, dict) and isinstance(data.get("model"), dict):
        data = data["model"]
    if not isinstance(data, dict):
        raise ValueError(f"fixture model {p}: expected a JSON object")
    try:
        FixtureModel.from_dict(data)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"fixture model {p}: {exc}") from None
    return FixtureUse(dict(data), None, f"file {p}")


def from_store(store, fixture_id: str) -> FixtureUse | None:
    row = store.latest_fixture_model(fixture_id) if store is not None else None
    return None if row is None else FixtureUse(row["model"], row["version"], f"records store ({fixture_id})")


def from_sim_truth(truth: dict) -> FixtureUse:
    """The simulated bay's true fixture (fixtures.fixture.FixtureModel.truth()): the accuracy benchmark's
    "given" model, the best a characterisation could find."""
    keys = ("level_x_deg", "level_y_deg", "outer_offset_deg", "inner_offset_deg", "nonorth_deg", "mounts_deg")
    model = {k: truth[k] for k in keys}
    # the axes' ring-down (the recipe's model settles): a spring of compliance share c rings c·d/ω² per d
    ring = {a: RingDown.from_compliance(ax["ring_hz"], ax["ring_damping"], ax["ring_compliance"]).as_dict()
            for a in ("outer", "inner") if (ax := truth.get(a) or {}).get("ring_hz") and ax.get("ring_compliance")}
    if ring:
        model["ring"] = ring
    return FixtureUse(model, None, f"the simulated bay's truth ({truth.get('source')})")


class FixtureModelMissing(ValueError):
    """A case-frame run with no fixture model that covers its plate: calibrating anyway would be wrong by the
    fixture's level error and the slots' mountings, so the run is refused (a simulated bay characterises)."""

    def __init__(self, fixture_id: str, missing_slots: list[int] | None = None, version: int | None = None):
        self.fixture_id, self.missing_slots, self.version = fixture_id, missing_slots, version
        if missing_slots:
            what = (f"fixture {fixture_id}'s model v{version} has no mounting for slot(s) "
                    f"{', '.join(str(s + 1) for s in missing_slots)}")
        else:
            what = f"fixture {fixture_id} has no fixture model in the records store"
        super().__init__(f"{what}: a case-frame calibration needs one; characterise the fixture first "
                         f"(station fixture characterise --fixture-id {fixture_id} ...)")


def covers(use: FixtureUse, slots) -> list[int]:
    """The 0-based slots of `slots` the model has no mounting for (an ideal use covers every slot)."""
    if use.ideal:
        return []
    known = {int(k) for k in use.model.get("mounts_deg", {})}
    return sorted(set(slots) - known)


def resolve(plan, fixture_id: str, store, given: FixtureUse | None, slots) -> FixtureUse | None:
    """The model a plan calibrates with: None for a fixture-frame plan; `given` (a file, the sim's truth, or
    none for an ideal simulated fixture) if any; else the store's latest for `fixture_id`, which must know
    every slot of the plate. Raises FixtureModelMissing otherwise, and lets a store error through."""
    if plan.settings.get("calibration_frame", "case") != "case":
        return None
    if given is not None:
        return given
    found = from_store(store, fixture_id) if hasattr(store, "latest_fixture_model") else None
    if found is None:
        raise FixtureModelMissing(fixture_id)
    missing = covers(found, slots)
    if missing:
        raise FixtureModelMissing(fixture_id, missing, found.version)
    return found
