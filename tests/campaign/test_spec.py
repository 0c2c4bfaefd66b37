"""The campaign file: grid expansion, generic ExperimentConfig keys, ids, clear errors (exit 2)."""

import dataclasses
import textwrap

import pytest

from pmpc_offboard.campaign.cells import canonical, jsonable
from pmpc_offboard.campaign.spec import load_plan, plan_from_dict
from pmpc_offboard.cli import main
from pmpc_offboard.errors import ConfigError
from pmpc_offboard.experiment.reproduce import ExperimentConfig

BASE = {"campaign": {"controllers": ["pmpc", "nominal_mpc"], "seeds": [0, 1]}}


def plan(doc, tmp_path=None):
    return plan_from_dict(doc, tmp_path or ".", default_name="t")


def test_grid_is_the_product_of_its_arrays_times_controllers_and_seeds():
    p = plan({**BASE, "experiment": {"duration_s": 4.0},
              "grid": {"trajectory": ["helix", "circle", "figure8"],
                       "interface": ["attitude", "torque"]}})
    assert len(p.conditions) == 6 and len(p.cells) == 6 * 2 * 2
    assert p.conditions[0].label == "trajectory=helix, interface=attitude"
    assert p.conditions[1].label == "trajectory=helix, interface=torque"
    assert len({c.id for c in p.cells}) == len(p.cells)
    c = p.cells[0]
    assert c.config.duration_s == 4.0 and c.config.controllers == ("pmpc",)
    assert c.config.trajectory == "helix" and c.config.interface.value == "attitude"


def test_cells_of_a_condition_differ_only_in_controller_and_seed():
    p = plan({**BASE, "grid": {"horizon": [10, 20]}})
    for cond in p.conditions:
        cells = [c for c in p.cells if c.condition == cond.id]
        assert len(cells) == 4
        stripped = {canonical({**jsonable(c.config), "controllers": None, "seed": None})
                    for c in cells}
        assert len(stripped) == 1


def test_ids_are_stable_hashes_of_the_resolved_config():
    a = plan({**BASE, "grid": {"horizon": [10, 20]}})
    b = plan({**BASE, "grid": {"horizon": [10, 20]}})
    assert [c.id for c in a.cells] == [c.id for c in b.cells]
    # the default written out resolves to the same configuration, hence the same id
    c = plan({**BASE, "experiment": {"horizon": 20}})
    assert {x.id for x in c.cells} <= {x.id for x in a.cells}
    d = plan({**BASE, "experiment": {"horizon": 21}})
    assert not {x.id for x in d.cells} & {x.id for x in a.cells}


def test_seeds_as_a_range():
    p = plan({"campaign": {"controllers": ["pmpc"], "seeds": {"start": 2, "stop": 12, "step": 5}}})
    assert p.settings.seeds == (2, 7)


@pytest.mark.parametrize("field", [f.name for f in dataclasses.fields(ExperimentConfig)
                                   if f.name not in ("controllers", "seed")])
def test_every_experiment_field_is_sweepable(field):
    # generic mapping: any field, with its default as the one grid value, builds the cells
    value = jsonable(getattr(ExperimentConfig(), field))
    p = plan({**BASE, "grid": {field: [value]}})
    assert len(p.cells) == 4
    assert jsonable(getattr(p.cells[0].config, field)) == value


def test_scenario_overrides_sweep_one_axis_per_key():
    p = plan({**BASE, "grid": {"scenario_overrides": {
        "impulse.force_ned_n": [[0.25, 0, 0], [1.0, 0, 0]],
        "impulse.duration_s": [0.5, 1.0, 2.0]}}})
    assert len(p.conditions) == 6
    assert p.axes == ("scenario_overrides.impulse.force_ned_n",
                      "scenario_overrides.impulse.duration_s")
    last = next(c for c in p.cells if c.condition == p.conditions[-1].id).config
    assert last.scenario_overrides == {"impulse.force_ned_n": [1.0, 0, 0],
                                       "impulse.duration_s": 2.0}
    assert p.conditions[-1].label == "impulse.force_ned_n=[1, 0, 0], impulse.duration_s=2"


def test_scenario_from_a_toml_file_is_inlined(tmp_path):
    (tmp_path / "gusty.toml").write_text(textwrap.dedent("""
        [scenario]
        name = "gusty"
        base = "paper"
        [scenario.wind]
        gust_rms_m_s = [0.3, 0.3, 0.1]
    """))
    (tmp_path / "c.toml").write_text(textwrap.dedent("""
        [campaign]
        controllers = ["nominal_mpc"]
        seeds = [0]
        [grid]
        scenario = ["paper", "gusty.toml"]
    """))
    p = load_plan(tmp_path / "c.toml")
    assert [c.label for c in p.conditions] == ["scenario=paper", "scenario=gusty"]
    cfg = p.cells[1].config
    assert cfg.scenario["wind"]["gust_rms_m_s"] == [0.3, 0.3, 0.1]
    assert p.settings.name == "c"


@pytest.mark.parametrize(("doc", "match"), [
    ({**BASE, "grid": {"horizn": [10]}}, r"grid.horizn: unknown key; known: .*horizon"),
    ({**BASE, "experiment": {"duration": 4}}, r"experiment.duration: unknown key"),
    ({**BASE, "grid": {"horizon": ["ten"]}}, r"grid.horizon\[0\]: expected an integer"),
    ({**BASE, "grid": {"horizon": 10}}, r"grid.horizon: expected a non-empty array"),
    ({**BASE, "grid": {"horizon": [0]}}, r"horizon must be >= 1"),
    ({**BASE, "grid": {"interface": ["thrust"]}}, r"'thrust' is not one of"),
    ({**BASE, "grid": {"seed": [1, 2]}}, r"grid.seed: a cell has one seed; set campaign.seeds"),
    ({**BASE, "experiment": {"controllers": ["pmpc"]}}, r"set campaign.controllers"),
    ({"campaign": {"controllers": ["pmpc", "magic"], "seeds": [0]}}, r"unknown \['magic'\]"),
    ({"campaign": {"controllers": ["pmpc"], "seeds": [0], "colour": 1}},
     r"unknown key\(s\) campaign.colour"),
    ({"campaign": {"controllers": ["pmpc"]}}, r"campaign.seeds is required"),
    ({"campaign": {"controllers": ["pmpc"], "seeds": [0, 0]}}, r"repeated seeds"),
    ({"campaign": {"controllers": ["pmpc"], "seeds": [0], "references": ["oracle_mpc"]}},
     r"not in campaign.controllers"),
    ({"campaign": {"controllers": ["pmpc"], "seeds": [0], "headline": "rmse"}},
     r"campaign.headline: 'rmse' unknown"),
    ({**BASE, "experiment": {"horizon": 10}, "grid": {"horizon": [10, 20]}},
     r"both in \[experiment\] and \[grid\]"),
    ({**BASE, "grid": {"scenario_overrides": {"impulse.duration_s": [-1.0]}}},
     r"impulse.duration_s.*must be > 0"),
    ({**BASE, "grid": {"scenario": ["nominal"], "scenario_overrides": {"impulse.t_s": [3.0]}}},
     r"has no impulse event"),
    ({**BASE, "runs": {}}, r"unknown table\(s\) \['runs'\]"),
])
def test_bad_keys_and_values_are_config_errors_naming_them(doc, match):
    with pytest.raises(ConfigError, match=match):
        plan(doc)


def test_cli_exits_2_with_the_key_named(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[campaign]\ncontrollers = ["pmpc"]\nseeds = [0]\n[grid]\nhorizn = [5]\n')
    assert main(["campaign", "--config", str(cfg), "--out", str(tmp_path / "o")]) == 2
    assert "grid.horizn: unknown key" in capsys.readouterr().err
    cfg.write_text("[campaign\n")
    assert main(["campaign", "--config", str(cfg), "--out", str(tmp_path / "o")]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    assert main(["campaign", "--out", str(tmp_path / "o")]) == 2
    assert main(["campaign", "report", str(tmp_path / "nothing")]) == 2
    assert "no plan.json" in capsys.readouterr().err
