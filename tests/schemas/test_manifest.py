"""campaign.toml: parsed into the campaign model, every error names the file and the key."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from windscope.errors import ManifestError
from windscope.schemas.campaign import CampaignFacts
from windscope.schemas.manifest import dumps_toml, load_campaign

GOOD = """
[campaign]
name = "field-2021"
licence = "CC-BY-4.0"
test_flights = ["f1"]

[site]
lat = 49.26
lon = -123.25
alt = 80.0

[vehicle]
name = "quad"
mass_kg = 3.2
thrust_constant = 3.41e-5
rotor_count = 4
spin = [1, 1, -1, -1]

[[stations]]
id = "sonic_a"
model = "Gill WindSonic 60"
position = [0.0, 0.0, 2.0]

[[flights]]
id = "f1"
pattern = "hover"
files = { pixhawk = "raw/f1.BIN", sonic_a = "raw/sonic.txt" }
clock_overrides = { pixhawk = { offset_s = 1.5, drift_ppm = 3.0, reason = "by hand" } }
"""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "campaign.toml"
    path.write_text(text)
    return path


def test_a_good_manifest_parses(tmp_path: Path) -> None:
    campaign = load_campaign(_write(tmp_path, GOOD).parent)
    assert campaign.name == "field-2021" and campaign.site.lat == 49.26
    assert campaign.vehicle.spin == (1, 1, -1, -1) and campaign.vehicle.rotor_count == 4
    assert campaign.station("sonic_a").position == (0.0, 0.0, 2.0)
    flight = campaign.flight("f1")
    assert flight.files["pixhawk"] == (tmp_path / "raw" / "f1.BIN").resolve()
    assert flight.clock_overrides["pixhawk"].offset_s == 1.5
    assert campaign.test_flights == ("f1",)


@pytest.mark.parametrize(
    ("change", "pattern"),
    [
        (("mass_kg = 3.2", "mass_kg = -1.0"), r"campaign\.toml: key 'vehicle\.mass_kg': -1\.0 is outside"),
        (("mass_kg = 3.2", "mass_kg = 'heavy'"), r"key 'vehicle\.mass_kg': must be a finite number"),
        (("lat = 49.26\n", ""), r"key 'site\.lat': is required but missing"),
        (("spin = [1, 1, -1, -1]", "spin = [1, 1, -1]"), r"key 'vehicle\.spin': must list \+1 or -1 for each of the 4"),
        (
            ('"raw/f1.BIN"', '"../outside.BIN"'),
            r"key 'flights\[0\]\.files\.pixhawk': '\.\./outside\.BIN' points outside",
        ),
        (('"raw/f1.BIN"', '"/etc/passwd"'), r"key 'flights\[0\]\.files\.pixhawk': '/etc/passwd' is absolute"),
        (('test_flights = ["f1"]', 'test_flights = ["f9"]'), r"key 'campaign\.test_flights': must list flight ids"),
        (('name = "field-2021"', 'name = "field 2021!"'), r"key 'campaign\.name': 'field 2021!' is not an id"),
        (("clock_overrides = { pixhawk", "clock_overrides = { rover"), r"clock_overrides\.rover': names a device"),
        (('id = "sonic_a"', "id = 7"), r"key 'stations\[0\]\.id': must be a string"),
    ],
)
def test_errors_name_the_file_and_the_key(tmp_path: Path, change: tuple[str, str], pattern: str) -> None:
    old, new = change
    assert old in GOOD
    with pytest.raises(ManifestError, match=pattern):
        load_campaign(_write(tmp_path, GOOD.replace(old, new, 1)))


def test_missing_and_malformed_files(tmp_path: Path) -> None:
    with pytest.raises(ManifestError, match=r"campaign\.toml: file not found; `windscope simulate DIR`"):
        load_campaign(tmp_path)
    with pytest.raises(ManifestError, match="is not valid TOML"):
        load_campaign(_write(tmp_path, "[campaign\nname ="))
    two = GOOD + '\n[[flights]]\nid = "f1"\nfiles = { pixhawk = "raw/f2.BIN" }\n'
    with pytest.raises(ManifestError, match=r"key 'flights\[1\]\.id': 'f1' is used by two flights"):
        load_campaign(_write(tmp_path, two))


def test_symlinked_file_outside_the_campaign_is_refused(tmp_path: Path) -> None:
    outside = tmp_path.parent / f"{tmp_path.name}-outside.BIN"
    outside.write_bytes(b"x")
    (tmp_path / "raw").mkdir()
    (tmp_path / "raw" / "f1.BIN").symlink_to(outside)
    with pytest.raises(ManifestError, match="points outside the campaign folder"):
        load_campaign(_write(tmp_path, GOOD))


def test_dumps_toml_round_trips(tmp_path: Path) -> None:
    document = {
        "campaign": {"name": "c1", "licence": "CC0", "test_flights": []},
        "site": {"lat": 1.0, "lon": 2.0, "alt": 3.0},
        "vehicle": {"mass_kg": 3.2, "thrust_constant": 3.41e-5, "rotor_count": 4, "spin": [1, 1, -1, -1]},
        "flights": [{"id": "a", "pattern": "hover", "notes": 'say "hi"\nthere', "files": {"pixhawk": "a.BIN"}}],
    }
    campaign = load_campaign(_write(tmp_path, dumps_toml(document)))
    assert campaign.flight("a").notes == 'say "hi"\nthere'


def test_site_time_zone_is_optional_and_checked(tmp_path: Path) -> None:
    assert load_campaign(_write(tmp_path, GOOD)).site.timezone == "UTC"
    zoned = GOOD.replace("alt = 80.0\n", 'alt = 80.0\ntimezone = "America/Vancouver"\n')
    assert load_campaign(_write(tmp_path, zoned)).site.timezone == "America/Vancouver"
    for bad in ("Mars/Olympus", "localtime", "+02:00"):
        with pytest.raises(ManifestError, match=rf"key 'site.timezone': '{re.escape(bad)}' is not an IANA time zone"):
            load_campaign(_write(tmp_path, GOOD.replace("alt = 80.0\n", f'alt = 80.0\ntimezone = "{bad}"\n')))


def test_the_warehouse_keeps_the_site_time_zone(tmp_path: Path) -> None:
    zoned = GOOD.replace("alt = 80.0\n", 'alt = 80.0\ntimezone = "Europe/Berlin"\n')
    # The document as the warehouse stores it: JSON, where tuples become lists.
    document = json.loads(json.dumps(CampaignFacts.from_campaign(load_campaign(_write(tmp_path, zoned))).to_dict()))
    site = CampaignFacts.from_dict(document, "campaign.json").site
    assert site is not None and site.timezone == "Europe/Berlin"
    del document["site"]["timezone"]  # as written before sites declared a zone
    site = CampaignFacts.from_dict(document, "campaign.json").site
    assert site is not None and site.timezone == "UTC"
