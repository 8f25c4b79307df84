"""Parameters: thesis defaults, assumed values marked, TOML overrides, clear rejections."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from sim import ParameterError, Params, Scenario, load_params
from sim.assumed import ASSUMED
from sim.params import SECTIONS, dump_toml


def test_defaults_are_table_10_1() -> None:
    p = Params()
    assert p.powertrain.j_m == 0.04
    assert p.powertrain.j_v == 135.120
    assert p.powertrain.gear_ratios == (2.08, 1.48, 0.97)
    assert p.powertrain.final_ratio == 3.73
    assert p.powertrain.k_2 == 15000.0
    assert p.synchronizer.c_sr == 0.9604
    assert p.synchronizer.n_prongs == 8
    assert p.synchronizer.f_a == 38.0
    assert p.synchronizer.k_rg == (2500.0, 2500.0, 2500.0)


def test_every_unstated_value_is_assumed_with_a_reason() -> None:
    p = Params()
    seen = set()
    for section in SECTIONS:
        obj = getattr(p, section)
        for f in dataclasses.fields(obj):
            src = f.metadata.get("source", "")
            if src.startswith("assumed: "):
                name = src.removeprefix("assumed: ")
                seen.add(name)
                assert getattr(obj, f.name) == ASSUMED[name].value
                assert len(ASSUMED[name].reason) > 20
    assert seen == set(ASSUMED), set(ASSUMED) - seen


@pytest.mark.parametrize(
    ("section", "field", "value", "needle"),
    [
        ("powertrain", "j_m", -0.01, "powertrain.j_m"),
        ("powertrain", "k_3", 0.0, "powertrain.k_3"),
        ("synchronizer", "dog_chamfer_deg", 90.0, "(0, 90) deg"),
        ("synchronizer", "ring_chamfer_deg", 0.0, "(0, 90) deg"),
        ("synchronizer", "k_rg", (2500.0, -1.0, 2500.0), "synchronizer.k_rg"),
        ("numerics", "dt_s", 0.0, "numerics.dt_s"),
        ("numerics", "dt_s", -1e-5, "(0, 5e-05]"),
        ("numerics", "dt_s", 1e-4, "numerics.dt_s"),
    ],
)
def test_invalid_values_name_field_and_range(
    section: str, field: str, value: object, needle: str
) -> None:
    with pytest.raises(ParameterError, match=None) as info:
        Params().replace(**{section: {field: value}})
    assert needle in str(info.value)


def test_unknown_gear_is_rejected() -> None:
    with pytest.raises(ParameterError, match="unknown gear 4"):
        Scenario(gears=(1, 4))
    with pytest.raises(ParameterError, match="no shift"):
        Scenario(gears=(2, 2))


def test_toml_overrides_and_round_trip(tmp_path: Path) -> None:
    f = tmp_path / "p.toml"
    f.write_text("[synchronizer]\nk_rg = [1500, 2000, 3500]\n[control]\ndspeed_rpm = 30\n")
    p = load_params(f)
    assert p.synchronizer.k_rg == (1500.0, 2000.0, 3500.0)
    assert p.control.dspeed_rpm == 30.0
    g = tmp_path / "all.toml"
    g.write_text(dump_toml(p))
    assert load_params(g) == p


def test_toml_errors_name_the_file(tmp_path: Path) -> None:
    f = tmp_path / "bad.toml"
    f.write_text("[synchronizer]\nk_sprng = 1\n")
    with pytest.raises(ParameterError, match=r"bad\.toml: unknown field synchronizer\.k_sprng"):
        load_params(f)
    f.write_text("[powertrain]\nj_v = -3\n")
    with pytest.raises(ParameterError, match=r"bad\.toml: powertrain\.j_v = -3"):
        load_params(f)
    with pytest.raises(ParameterError, match="not found"):
        load_params(tmp_path / "missing.toml")


def test_geometry_is_checked_together() -> None:
    with pytest.raises(ParameterError, match="x_1 < x_2 < x_max"):
        Params().replace(synchronizer={"x_2": 20e-3})
    with pytest.raises(ParameterError, match="chamfer_axial_m"):
        Params().replace(synchronizer={"chamfer_axial_m": 3e-3})
