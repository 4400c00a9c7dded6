"""Parameter PyTrees: construction, validation, TOML round trip, PyTree behaviour."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from redpar import (
    DriveParams,
    FrictionParams,
    ParameterError,
    PDGains,
    PlantParams,
    RobotParams,
    SMCGains,
    load_toml,
    save_toml,
)


def test_paper_robot_matches_table_one():
    p = RobotParams.paper()
    np.testing.assert_allclose(p.base_positions[2], [0.205, 0.41 * np.sqrt(3) / 2])
    assert float(p.proximal_length) == 0.2 and float(p.distal_length) == 0.2
    np.testing.assert_allclose(p.proximal_mass, 104.65e-3)
    np.testing.assert_allclose(p.distal_inertia, 6.01e-4)
    np.testing.assert_array_equal(p.working_mode, [1, 1, 1])
    assert float(p.end_effector_mass) == 0.0
    np.testing.assert_array_equal(p.actuator_inertia, 0.0)


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"proximal_mass": -0.1}, "proximal_mass must be > 0"),
        ({"distal_inertia": 0.0}, "distal_inertia must be > 0"),
        ({"working_mode": (1, 2, 1)}, "working_mode"),
        ({"base_positions": [[0, 0], [0, 0], [0.2, 0.3]]}, "coincide"),
        ({"base_positions": [[0, 0], [2.0, 0], [0.2, 0.3]]}, "cannot meet"),
        ({"proximal_length": 0.0}, "proximal_length must be > 0"),
        ({"end_effector_mass": -1.0}, "end_effector_mass"),
        ({"gravity": (0.0, np.nan)}, "finite"),
        ({"proximal_mass": [0.1, 0.1]}, "shape"),
        ({"distal_com": "heavy"}, "expected a number, got the string"),
    ],
)
def test_invalid_robot_params_raise(changes, match):
    with pytest.raises(ParameterError, match=match):
        RobotParams.paper().replace(**changes)


def test_other_params_validate():
    with pytest.raises(ParameterError, match="gear_ratio"):
        DriveParams(gear_ratio=0)
    with pytest.raises(ParameterError, match="coulomb"):
        FrictionParams(coulomb=-0.1)
    with pytest.raises(ParameterError, match="kp"):
        PDGains(kp=0.0, kv=5.0)
    with pytest.raises(ParameterError, match="beta"):
        SMCGains(lam=7.5, k=8.0, beta=-1.0)
    with pytest.raises(ParameterError, match="DriveParams"):
        PlantParams(drive=FrictionParams(), friction=FrictionParams())


def test_params_are_frozen_pytrees():
    p = RobotParams.paper()
    with pytest.raises(AttributeError):
        p.proximal_mass = 1.0  # type: ignore[misc]
    leaves, tree = jax.tree_util.tree_flatten(p)
    assert len(leaves) == 13
    p2 = jax.tree_util.tree_unflatten(tree, leaves)
    np.testing.assert_array_equal(p2.base_positions, p.base_positions)
    doubled = jax.tree_util.tree_map(lambda x: 2 * x, PDGains.paper())
    np.testing.assert_allclose(doubled.kp, 220.0)


def test_plant_adds_reflected_rotor_inertia():
    plant = PlantParams.default()
    robot = plant.robot(RobotParams.paper())
    np.testing.assert_allclose(robot.actuator_inertia, 50.0**2 * 1.0e-6)
    assert float(plant.drive.rad_per_count) == pytest.approx(2 * np.pi / (500 * 50))


def test_toml_round_trip(tmp_path):
    robot = RobotParams.paper((1, -1, 1)).replace(end_effector_mass=0.2)
    path = save_toml(
        tmp_path / "p.toml",
        robot=robot,
        smc=SMCGains(lam=5.0, k=6.0, beta=30.0),
        friction=FrictionParams(coulomb=0.1),
    )
    loaded = load_toml(path)
    np.testing.assert_array_equal(loaded["robot"].working_mode, [1, -1, 1])
    assert float(loaded["robot"].end_effector_mass) == 0.2
    np.testing.assert_allclose(loaded["smc"].beta, 30.0)
    np.testing.assert_allclose(loaded["friction"].coulomb, 0.1)


def test_partial_toml_falls_back_to_paper(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("[robot]\nworking_mode = [-1, -1, -1]\n")
    r = load_toml(f)["robot"]
    np.testing.assert_array_equal(r.working_mode, [-1, -1, -1])
    np.testing.assert_allclose(r.proximal_mass, 104.65e-3)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[robot\n", "not valid TOML"),
        ("[robots]\n", "unknown table"),
        ("[robot]\nlength = 3\n", "unknown key"),
        ("[robot]\nproximal_mass = -1\n", "proximal_mass must be > 0"),
        ("[robot]\nproximal_mass = { a = 1 }\n", "proximal_mass"),
        ("robot = 3\n", "must be a table"),
    ],
)
def test_malformed_toml_raises(tmp_path, text, match):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ParameterError, match=match):
        load_toml(f)


def test_missing_toml_raises(tmp_path):
    with pytest.raises(ParameterError, match="no such"):
        load_toml(tmp_path / "nope.toml")


@pytest.mark.parametrize(
    ("value", "match"),
    [
        (True, "the boolean True"),  # NumPy would read it as 1.0
        ([1.0, False, 1.0], "the boolean False"),
        (np.array([True, True, True]), "dtype bool"),
        ("0.1", "the string '0.1'"),  # NumPy would read it as 0.1
        (10**400, "about 400 digits"),  # NumPy raises OverflowError
        (None, "got NoneType"),
        ({"a": 1.0}, "got dict"),
        ([[[0.1]]], "shape"),
    ],
)
def test_strict_parameter_types(value, match):
    with pytest.raises(ParameterError, match=match) as exc:
        RobotParams.paper().replace(proximal_mass=value)
    assert "proximal_mass" in str(exc.value)


def test_strict_types_accept_every_numeric_kind():
    """Python ints and floats, NumPy integer/float scalars and arrays, JAX arrays: all numbers."""
    g = SMCGains(lam=np.int64(7), k=jax.numpy.asarray([8.0, 9.0]), beta=np.array([40, 41], dtype=np.int32))
    np.testing.assert_array_equal(g.lam, [7.0, 7.0])
    np.testing.assert_array_equal(g.k, [8.0, 9.0])
    assert g.beta.dtype == np.float64 and g.beta.tolist() == [40.0, 41.0]


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (
            "[robot]\nproximal_mass = true\n",
            r"\[robot\]: RobotParams.proximal_mass: expected a number, got the boolean",
        ),
        ("[smc]\nbeta = " + "9" * 400 + "\n", r"\[smc\]: SMCGains.beta: the integer of about 400 digits"),
        ("[smc]\nbeta = " + "9" * 5000 + "\n", "not a usable TOML file"),  # beyond Python's int parsing
        ("[smc]\nbeta = " + "[" * 100_000 + "]" * 100_000 + "\n", "nested too deeply"),
        (
            '[drive]\ngear_ratio = "50"\n',
            r"\[drive\]: DriveParams.gear_ratio: expected a number, got the string",
        ),
        ("[friction]\nviscous = nan\n", "must be finite"),
    ],
)
def test_toml_values_that_are_not_numbers(tmp_path, text, match):
    f = tmp_path / "p.toml"
    f.write_text(text)
    with pytest.raises(ParameterError, match=match):
        load_toml(f)
