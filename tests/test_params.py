"""Parameter PyTrees: construction, validation, TOML round trip, PyTree behaviour."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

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


# --------------------------------------------------------------------------- unknown names, overflow


def test_every_unknown_table_and_key_is_named_with_the_nearest(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("[drives]\n[robot]\nproximal_mas = 0.1\nbase_position = 1\n[pd]\nkvv = 5\n")
    with pytest.raises(ParameterError) as exc:
        load_toml(f)
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg == (f"{f}: unknown table 'drives' (did you mean 'drive'?); [robot]: unknown keys "
                   "'proximal_mas' (did you mean 'proximal_mass'?), 'base_position' (did you mean "
                   "'base_positions'?); [pd]: unknown key 'kvv' (did you mean 'kv'?)")


def test_a_key_with_no_near_name_lists_the_valid_ones():
    with pytest.raises(ParameterError, match=r"^PDGains: unknown key 'qqq' \(allowed: kp, kv\)$"):
        PDGains.from_dict({"kp": 1.0, "kv": 1.0, "qqq": 2.0})


@pytest.mark.parametrize(("changes", "field"), [
    ({"proximal_length": 1e308, "distal_length": 1e308}, "proximal_length"),  # their sum overflows
    ({"proximal_mass": [0.1, 1e61, 0.1]}, "proximal_mass"),
    ({"gravity": (-1e200, 0.0)}, "gravity"),
])
def test_values_that_would_overflow_are_refused_without_a_warning(changes, field):
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(ParameterError, match=rf"RobotParams\.{field}: .* would overflow float64"):
            RobotParams.paper().replace(**changes)
    assert caught == []  # no NumPy RuntimeWarning: the overflow is the error itself


def test_large_but_computable_values_are_accepted():
    # the bound is a magnitude, not a physical range (that is the artifact's envelope): 1e60 passes
    r = RobotParams.paper().replace(end_effector_mass=1e60)
    assert float(r.end_effector_mass) == 1e60


# --------------------------------------------------------------------------- readable TOML


def test_written_toml_is_readable(tmp_path):
    path = save_toml(tmp_path / "p.toml", robot=RobotParams.paper((1, -1, 1)), drive=DriveParams(),
                     friction=FrictionParams(), pd=PDGains.paper(), smc=SMCGains.paper())
    text = path.read_text()
    lines = text.splitlines()
    assert "[robot]" in lines and "[smc]" in lines
    assert "gear_ratio = 50" in lines and "dac_bits = 14" in lines and "encoder_cpr = 500" in lines
    assert "working_mode = [1, -1, 1]" in lines and "beta = [40, 40]" in lines
    assert "base_positions = [[0, 0], [0.41, 0], [0.205, 0.3550704155516198]]" in lines
    assert "rotor_inertia = 1e-06" in lines and "sample_period = 0.001" in lines
    # every value on its own line: no array is spread over lines, no line holds a bare number
    for line in lines:
        assert line == "" or line.startswith("[") or " = " in line, line
        assert line.count("[") == line.count("]"), line


def _assert_same(a, b):
    for name in a._shapes:
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        assert x.shape == y.shape and np.array_equal(x, y), name
        assert np.array_equal(np.signbit(x), np.signbit(y)), name  # -0.0 too


finite = st.floats(min_value=1e-9, max_value=1e3, allow_nan=False, allow_subnormal=False)
anything = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False)


@given(
    masses=st.lists(finite, min_size=3, max_size=3),
    payload=st.one_of(st.just(0.0), st.integers(0, 10).map(float), finite),
    gravity=st.tuples(anything, anything),
    mode=st.tuples(*[st.sampled_from([1, -1])] * 3),
    gear=st.one_of(st.integers(1, 200).map(float), finite),
    offsets=st.lists(anything, min_size=3, max_size=3),
    lam=st.lists(finite, min_size=2, max_size=2),
)
def test_toml_round_trip_is_exact(tmp_path_factory, masses, payload, gravity, mode, gear, offsets, lam):
    robot = RobotParams.paper(mode).replace(proximal_mass=masses, end_effector_mass=payload, gravity=gravity)
    drive = DriveParams(gear_ratio=gear, home_offset=offsets)
    smc = SMCGains(lam=lam, k=8.0, beta=40.0)
    path = save_toml(tmp_path_factory.mktemp("rt") / "p.toml", robot=robot, drive=drive, smc=smc)
    back = load_toml(path)
    _assert_same(robot, back["robot"])
    _assert_same(drive, back["drive"])
    _assert_same(smc, back["smc"])
