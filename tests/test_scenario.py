"""Scenario files: everything wrong is refused before any work, naming the field."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from seethrough.scenario import ScenarioError, ScenarioFileError, load_scenario


def _base() -> dict:
    return {
        "grid": {"shape": [16, 16], "resolution": 0.1},
        "truth": {"map": "fig13", "alpha": 10.0},
        "laser": {"source": "simulate", "waypoints": "perimeter", "margin": 0.1, "seed": 1},
        "wireless": {"source": "simulate", "rate": 10.0, "sigma0": 0.1, "seed": 2},
        "method": {"name": "both"},
    }


def _write(tmp_path: Path, data: dict, name: str = "sc.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_valid_scenario_fills_defaults(tmp_path: Path) -> None:
    sc = load_scenario(_write(tmp_path, _base()))
    assert sc.grid.shape == (16, 16) and sc.grid.resolution == 0.1
    assert sc.methods == ("bcs", "tv")
    assert sc.truth_map.shape == (16, 16)
    # The paper's 0.2 is for α = 1 maps: the default threshold scales with truth.alpha.
    assert sc.alpha_th() == pytest.approx(0.2 * 10.0)
    assert sc.laser["step"] == pytest.approx(0.2)  # two cells
    assert sc.name == "sc"


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda d: d["wireless"].update(rat=5), "wireless.rat"),
        (lambda d: d.update(extra=1), "extra"),
        (lambda d: d["method"].update(bcs={"zeta": 0.2, "sigma": 1}), "method.bcs.sigma"),
    ],
)
def test_unknown_key_is_named(tmp_path: Path, edit, field: str) -> None:
    data = _base()
    edit(data)
    with pytest.raises(ScenarioError, match=f"{field}: unknown key") as info:
        load_scenario(_write(tmp_path, data))
    assert info.value.field == field
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda d: d["wireless"].update(rate="lots"), "wireless.rate"),
        (lambda d: d["grid"].update(shape=[16, "a"]), "grid.shape"),
        (lambda d: d["grid"].update(resolution=-1), "grid.resolution"),
        (lambda d: d["laser"].update(source="sonar"), "laser.source"),
        (lambda d: d["method"].update(wireless_only="yes"), "method.wireless_only"),
        (lambda d: d["wireless"].update(seed=1.5), "wireless.seed"),
        (lambda d: d["laser"].update(waypoints=[[0.1, 0.2], [0.3]]), "laser.waypoints.1"),
    ],
)
def test_wrong_type_is_named(tmp_path: Path, edit, field: str) -> None:
    data = _base()
    edit(data)
    with pytest.raises(ValueError, match=field.replace(".", r"\.") + ": expected") as info:
        load_scenario(_write(tmp_path, data))
    assert info.value.field == field


def test_message_gives_file_and_line(tmp_path: Path) -> None:
    text = (
        "grid:\n  shape: [16, 16]\n  resolution: 0.1\n"
        "truth: {map: fig13}\n"
        "wireless:\n  source: simulate\n  rate: ten\n"
    )
    path = tmp_path / "lines.yaml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=r"lines\.yaml, line 7: wireless\.rate"):
        load_scenario(path)


def test_missing_file_is_named_and_relative_to_scenario(tmp_path: Path) -> None:
    data = _base()
    data["wireless"] = {"source": "csv", "measurements": "data/meas.csv"}
    data["calibration"] = {"K": -30.0, "eta": 2.0, "sigma0": 0.5}
    sub = tmp_path / "cfg"
    sub.mkdir()
    with pytest.raises(ScenarioFileError, match="wireless.measurements") as info:
        load_scenario(_write(sub, data))
    assert isinstance(info.value, ValueError) and isinstance(info.value, FileNotFoundError)
    assert str(sub / "data" / "meas.csv") in str(info.value)
    # The same relative path resolves against the scenario's folder, not the cwd.
    (sub / "data").mkdir()
    (sub / "data" / "meas.csv").write_text("tx_x,tx_y,rx_x,rx_y,rssi\n0,0,1,1,-40\n")
    sc = load_scenario(_write(sub, data))
    assert sc.wireless["measurements"] == sub / "data" / "meas.csv"


def test_missing_scenario_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nope.yaml"):
        load_scenario(tmp_path / "nope.yaml")


def test_inconsistent_sizes_are_refused(tmp_path: Path) -> None:
    data = _base()
    np.save(tmp_path / "truth.npy", np.zeros((12, 16), dtype=np.uint8))
    data["truth"] = {"map": "truth.npy"}
    with pytest.raises(ScenarioError, match=r"truth\.map: expected a map of shape \(16, 16\)"):
        load_scenario(_write(tmp_path, data))

    data = _base()
    np.save(tmp_path / "occ.npy", np.zeros((16, 20), dtype=np.int8))
    data["laser"] = {"source": "occupancy", "path": "occ.npy"}
    with pytest.raises(ScenarioError, match=r"laser\.path: expected an occupancy array"):
        load_scenario(_write(tmp_path, data))


def test_ros_laser_map_must_sit_on_the_grid(tmp_path: Path) -> None:
    """Same shape and resolution but another origin would fuse the laser map cells off."""
    from seethrough.grid import Grid
    from seethrough.rosmap import write_ros_map

    occ = np.zeros((16, 16), dtype=np.int8)
    write_ros_map(tmp_path / "on.yaml", occ, Grid((16, 16), 0.1))
    write_ros_map(tmp_path / "off.yaml", occ, Grid((16, 16), 0.1, origin=(0.5, 0.0)))
    data = _base()
    data["laser"] = {"source": "ros", "path": "on.yaml"}
    load_scenario(_write(tmp_path, data))
    data["laser"] = {"source": "ros", "path": "off.yaml"}
    with pytest.raises(ScenarioError, match=r"laser\.path: expected a ROS map of shape "
                       r"\(16, 16\), resolution 0\.1 and origin \[0, 0\] \(the grid\), got "
                       r"'shape \(16, 16\), resolution 0\.1, origin \[0\.5, 0\]'"):
        load_scenario(_write(tmp_path, data))


def test_update_rule_route_and_exponent_numbers_are_checked_up_front(tmp_path: Path) -> None:
    data = _base()
    data["method"] = {"name": "bcs", "bcs": {"update": "foo"}}
    with pytest.raises(ScenarioError, match=r"method\.bcs\.update: expected one of 'em', "
                       r"'fast', got 'foo'"):
        load_scenario(_write(tmp_path, data))
    data = _base()
    data["laser"] = {"source": "simulate", "waypoints": [[0.1, 0.1], [0.1, 0.1]]}
    with pytest.raises(ScenarioError, match=r"laser\.waypoints: expected at least two "
                       "distinct points"):
        load_scenario(_write(tmp_path, data))
    # PyYAML reads 1e-1 (no dot) as a string: it is still the number 0.1.
    path = tmp_path / "sc.yaml"
    path.write_text(yaml.safe_dump(_base(), sort_keys=False).replace("resolution: 0.1",
                                                                     "resolution: 1e-1"))
    assert load_scenario(path).grid.resolution == 0.1
    data = _base()
    data["method"] = {"name": "bcs", "bcs": {"sigma0": "1e-3"}}  # as PyYAML reads 1e-3
    assert load_scenario(_write(tmp_path, data)).method["bcs"]["sigma0"] == 1e-3


def test_source_specific_keys(tmp_path: Path) -> None:
    data = _base()
    data["laser"] = {"source": "none", "step": 0.2}
    with pytest.raises(ScenarioError, match=r"laser\.step: not used with laser\.source 'none'"):
        load_scenario(_write(tmp_path, data))
    data = _base()
    data["wireless"]["m"] = 10
    with pytest.raises(ScenarioError, match="exactly one of 'wireless.rate' and 'wireless.m'"):
        load_scenario(_write(tmp_path, data))
    data = _base()
    data["laser"] = {"source": "none"}
    data["wireless"]["rate_of"] = "unknown"
    with pytest.raises(ScenarioError, match=r"wireless\.rate_of"):
        load_scenario(_write(tmp_path, data))
    data = _base()
    data["wireless"] = {"source": "csv", "measurements": "m.csv"}
    (tmp_path / "m.csv").write_text("tx_x,tx_y,rx_x,rx_y,rssi\n0,0,1,1,-40\n")
    with pytest.raises(ScenarioError, match="calibration") as info:
        load_scenario(_write(tmp_path, data))
    assert info.value.field == "calibration"


def test_bad_measurement_file_is_refused_up_front(tmp_path: Path) -> None:
    data = _base()
    data["wireless"] = {"source": "csv", "measurements": "m.csv"}
    data["calibration"] = {"K": -30.0, "eta": 2.0}
    (tmp_path / "m.csv").write_text("tx_x,tx_y,rx_x,rx_y,rssi\n0,0,1,1,loud\n")
    with pytest.raises(ScenarioError, match=r"wireless\.measurements: .*line 2"):
        load_scenario(_write(tmp_path, data))


def test_measured_data_need_a_noise_level_for_tv(tmp_path: Path) -> None:
    data = _base()
    data["wireless"] = {"source": "csv", "measurements": "m.csv"}
    data["calibration"] = {"K": -30.0, "eta": 2.0}
    (tmp_path / "m.csv").write_text("tx_x,tx_y,rx_x,rx_y,rssi\n0,0,1,1,-40\n")
    with pytest.raises(ScenarioError, match="needs the noise level") as info:
        load_scenario(_write(tmp_path, data))
    assert info.value.field == "calibration.sigma0"
    data["method"] = {"name": "tv", "tv": {"constraint": "penalty"}}
    data["calibration"]["sigma0"] = 1.0
    with pytest.raises(ScenarioError, match="method.tv.mu"):
        load_scenario(_write(tmp_path, data))
    data["method"] = {"name": "bcs"}  # BCS starts EM from the paper's 10.34 dB instead
    del data["calibration"]["sigma0"]
    assert load_scenario(_write(tmp_path, data)).methods == ("bcs",)


def test_mapping_input_and_bag_slot() -> None:
    data = _base()
    data["laser"] = {"source": "bag", "path": __file__, "slam": True, "n_particles": 10}
    sc = load_scenario(data)
    assert sc.laser["slam"] is True and sc.laser["n_particles"] == 10
    data["laser"] = {"source": "bag"}
    with pytest.raises(ScenarioError, match="laser.path"):
        load_scenario(data)
