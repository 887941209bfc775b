"""isac_sim.vo_data (``isac-sim vo dataset``): what an installed package needs to run it."""

from __future__ import annotations

from pathlib import Path

from isac_sim.vo_data import DEFAULT_SCENARIO


def test_the_packaged_base_scenario_is_the_flagship_one():
    """``vo dataset`` reads its base scenario from inside the package (an installed wheel has
    no scenes/ folder); it must stay the same file as scenes/default.yaml."""
    root = Path(__file__).resolve().parents[1]
    assert DEFAULT_SCENARIO.read_bytes() == (root / "scenes" / "default.yaml").read_bytes()
