import math

import numpy as np
import pytest

from quadblf.errors import ConfigError
from quadblf.model.parameters import MAMBO, VehicleParams, mambo_rotor_coefficients


def test_table_one_defaults():
    v = VehicleParams()
    assert (v.m, v.Ix, v.Iy, v.Iz, v.g, v.l, v.Jr) == (
        0.063,
        58.2857e-6,
        71.9614e-6,  # the paper's value (MathWorks: 71.6914e-6)
        1e-4,
        9.81,
        0.0624,
        0.1021e-6,
    )


def test_dimensional_rotor_coefficients_match_notes():
    b, d = mambo_rotor_coefficients()
    assert b == pytest.approx(4.7200e-8, rel=1e-4)
    assert d == pytest.approx(1.1393e-10, rel=1e-4)
    assert MAMBO.b == b and MAMBO.d == d


def test_mambo_rotor_facts():
    # docs/paper-errata.md#rotor-coefficients: hover ~1809 rad/s, max total thrust 1.3066 N,
    # limits from w^2 = 13840.8 cmd
    assert MAMBO.hover_rotor_speed == pytest.approx(1809, abs=1.0)
    assert MAMBO.max_thrust == pytest.approx(1.3066, abs=2e-4)
    assert MAMBO.omega_min == pytest.approx(math.sqrt(13840.8 * 10), abs=0.05)
    assert MAMBO.omega_max == pytest.approx(math.sqrt(13840.8 * 500), abs=0.05)


def test_derived_coefficients_of_eq4():
    v = MAMBO
    assert v.a1 == pytest.approx((v.Iy - v.Iz) / v.Ix)
    assert v.a3 == pytest.approx(-v.Jr / v.Ix)
    assert v.a4 == pytest.approx((v.Iz - v.Ix) / v.Iy)
    assert v.a6 == pytest.approx(v.Jr / v.Iy)
    assert v.a7 == pytest.approx((v.Ix - v.Iy) / v.Iz)
    assert (v.b1, v.b2, v.b3, v.b4) == pytest.approx((1 / v.Ix, 1 / v.Iy, 1 / v.Iz, 1 / v.m))


@pytest.mark.parametrize(
    "field, value",
    [
        ("m", 0.0),
        ("m", -0.063),
        ("Ix", -1e-6),
        ("Iy", 0.0),
        ("Iz", float("nan")),
        ("l", float("inf")),
        ("b", 0.0),
        ("Jr", -1e-7),
        ("g", -9.81),
        ("omega_max", float("nan")),
    ],
)
def test_invalid_values_name_the_field(field, value):
    with pytest.raises(ConfigError) as info:
        VehicleParams(**{field: value})
    assert info.value.field == f"vehicle.{field}"
    assert isinstance(info.value, ValueError)
    assert f"vehicle.{field}" in str(info.value)


def test_speed_limits_must_be_ordered():
    with pytest.raises(ConfigError, match="omega_min"):
        VehicleParams(omega_min=3000.0)


def test_non_numbers_rejected():
    with pytest.raises(ConfigError, match="vehicle.m"):
        VehicleParams(m="heavy")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="vehicle.m"):
        VehicleParams(m=True)  # type: ignore[arg-type]


def test_relative_errors():
    v = MAMBO.with_errors(m=0.3, Ix=-0.2)
    assert v.m == pytest.approx(1.3 * MAMBO.m)
    assert v.Ix == pytest.approx(0.8 * MAMBO.Ix)
    assert v.Iy == MAMBO.Iy
    with pytest.raises(ConfigError, match="relative_error.m"):
        MAMBO.with_errors(m=-1.0)
    with pytest.raises(ConfigError, match="vehicle.mass"):
        MAMBO.with_errors(mass=0.1)


def test_from_dict_rejects_unknown_keys():
    with pytest.raises(ConfigError, match="vehicle.mass"):
        VehicleParams.from_dict({"mass": 1.0})
    assert VehicleParams.from_dict({"m": 0.07}).m == 0.07


def test_frozen():
    with pytest.raises(AttributeError):
        MAMBO.m = 1.0  # type: ignore[misc]
    assert np.allclose(
        MAMBO.nominal_vector(), [MAMBO.m, MAMBO.Ix, MAMBO.Iy, MAMBO.Iz, MAMBO.g, MAMBO.l, MAMBO.Jr]
    )
